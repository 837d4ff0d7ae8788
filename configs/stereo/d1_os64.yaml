# Table D.1, row 'Output-stride 64': the model of Table 1's row 'Stride 64' (same run,
# all seven metrics). Paper: abs_rel 0.1120, sq_rel 1.2025, rmse 5.716, log_rmse 0.201, a1 0.854, a2 0.948, a3 0.981; 58.4 M parameters.
base: t1_godard_os64.yaml
name: d1_os64
train:
  out_dir: runs/stereo/d1_os64
