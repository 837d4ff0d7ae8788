# Table D.3, row 'ASPP 1': 1 rate-1 ASPP module (the 1x1 module only) at output stride 32.
# Paper: abs_rel 0.1036, sq_rel 1.0123, rmse 5.403, log_rmse 0.187, a1 0.867, a2 0.955, a3 0.984; 44.1 M parameters.
base: _aspp.yaml
name: d3_os32_aspp_1
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1]}
train:
  out_dir: runs/stereo/d3_os32_aspp_1
