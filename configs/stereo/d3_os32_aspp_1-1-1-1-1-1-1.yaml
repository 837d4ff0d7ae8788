# Table D.3, row 'ASPP 1-1-1-1-1-1-1': 7 rate-1 ASPP modules (the 1x1 module + 6 3x3) at output stride 32.
# Paper: abs_rel 0.1025, sq_rel 0.9820, rmse 5.341, log_rmse 0.869, a1 0.957, a2 0.984, a3 0.983; 72.8 M parameters.
# The paper's row prints its columns shifted (log rmse 0.869 is a1, ...).
base: _aspp.yaml
name: d3_os32_aspp_1-1-1-1-1-1-1
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 1, 1, 1, 1, 1, 1]}
train:
  out_dir: runs/stereo/d3_os32_aspp_1-1-1-1-1-1-1
