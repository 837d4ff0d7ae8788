# Table D.1, row 'Output-stride 8': the model of Table 1's row 'Stride 8' (same run,
# all seven metrics). Paper: abs_rel 0.1068, sq_rel 1.0408, rmse 5.533, log_rmse 0.197, a1 0.859, a2 0.946, a3 0.979; 58.4 M parameters.
base: t1_godard_os8.yaml
name: d1_os8
train:
  out_dir: runs/stereo/d1_os8
