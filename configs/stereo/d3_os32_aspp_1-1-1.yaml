# Table D.3, row 'ASPP 1-1-1': 3 rate-1 ASPP modules (the 1x1 module + 2 3x3) at output stride 32.
# Paper: abs_rel 0.1020, sq_rel 0.9639, rmse 5.356, log_rmse 0.188, a1 0.868, a2 0.956, a3 0.983; 53.6 M parameters.
base: _aspp.yaml
name: d3_os32_aspp_1-1-1
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 1, 1]}
train:
  out_dir: runs/stereo/d3_os32_aspp_1-1-1
