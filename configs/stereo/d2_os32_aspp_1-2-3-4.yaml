# Table D.2, row 'Output-stride 32, ASPP 1-2-3-4': ASPP after the encoder with modules
# [1, 2, 3, 4] (a 1x1 module, then 3x3 modules with those atrous rates, + image pooling).
# Paper: abs_rel 0.1037, sq_rel 1.0007, rmse 5.446, log_rmse 0.190, a1 0.869, a2 0.954, a3 0.983; 58.4 M parameters.
base: _aspp.yaml
name: d2_os32_aspp_1-2-3-4
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 2, 3, 4]}
train:
  out_dir: runs/stereo/d2_os32_aspp_1-2-3-4
