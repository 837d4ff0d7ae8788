# Table D.3, row 'ASPP 1-1-1-1-1-1': 6 rate-1 ASPP modules (the 1x1 module + 5 3x3) at output stride 32.
# Paper: abs_rel 0.1024, sq_rel 0.9893, rmse 5.419, log_rmse 0.189, a1 0.868, a2 0.954, a3 0.982; 68.0 M parameters.
base: _aspp.yaml
name: d3_os32_aspp_1-1-1-1-1-1
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 1, 1, 1, 1, 1]}
train:
  out_dir: runs/stereo/d3_os32_aspp_1-1-1-1-1-1
