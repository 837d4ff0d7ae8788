# Table D.1, row 'Output-stride 32': the model of Table 1's row 'Stride 32' (same run,
# all seven metrics). Paper: abs_rel 0.1048, sq_rel 1.0353, rmse 5.458, log_rmse 0.191, a1 0.866, a2 0.949, a3 0.980; 58.4 M parameters.
base: t1_godard_os32.yaml
name: d1_os32
train:
  out_dir: runs/stereo/d1_os32
