# Table D.3, row 'ASPP 1-1-1-1-1': 5 rate-1 ASPP modules (the 1x1 module + 4 3x3) at output stride 32.
# Paper: abs_rel 0.1014, sq_rel 0.9703, rmse 5.303, log_rmse 0.186, a1 0.873, a2 0.955, a3 0.984; 63.3 M parameters.
base: _aspp.yaml
name: d3_os32_aspp_1-1-1-1-1
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 1, 1, 1, 1]}
train:
  out_dir: runs/stereo/d3_os32_aspp_1-1-1-1-1
