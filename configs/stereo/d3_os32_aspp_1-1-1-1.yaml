# Table D.3, row 'ASPP 1-1-1-1': 4 rate-1 ASPP modules at output stride 32, the model of
# Table D.2's row 'Output-stride 32, ASPP 1-1-1-1'. Paper: abs_rel 0.1021, sq_rel 0.9561, rmse 5.300, log_rmse 0.185, a1 0.870, a2 0.956, a3 0.984; 58.4 M parameters.
base: d2_os32_aspp_1-1-1-1.yaml
name: d3_os32_aspp_1-1-1-1
train:
  out_dir: runs/stereo/d3_os32_aspp_1-1-1-1
