# Table D.2, row 'Output-stride 32, ASPP 1-3-5-7': ASPP after the encoder with modules
# [1, 3, 5, 7] (a 1x1 module, then 3x3 modules with those atrous rates, + image pooling).
# Paper: abs_rel 0.1055, sq_rel 1.0374, rmse 5.421, log_rmse 0.191, a1 0.866, a2 0.951, a3 0.982; 58.4 M parameters.
base: _aspp.yaml
name: d2_os32_aspp_1-3-5-7
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 3, 5, 7]}
train:
  out_dir: runs/stereo/d2_os32_aspp_1-3-5-7
