# Table D.1, row 'Output-stride 16': the model of Table 1's row 'Stride 16' (same run,
# all seven metrics). Paper: abs_rel 0.1041, sq_rel 1.0097, rmse 5.362, log_rmse 0.191, a1 0.865, a2 0.951, a3 0.981; 58.4 M parameters.
base: t1_godard_os16.yaml
name: d1_os16
train:
  out_dir: runs/stereo/d1_os16
