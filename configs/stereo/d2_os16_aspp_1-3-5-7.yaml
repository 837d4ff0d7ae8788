# Table D.2, row 'Output-stride 16, ASPP 1-3-5-7': ASPP after the encoder with modules
# [1, 3, 5, 7] (a 1x1 module, then 3x3 modules with those atrous rates, + image pooling).
# Paper: abs_rel 0.1058, sq_rel 0.9803, rmse 5.472, log_rmse 0.192, a1 0.864, a2 0.95-, a3 0.981; 58.4 M parameters.
base: _aspp.yaml
name: d2_os16_aspp_1-3-5-7
model:
  encoder_args: {output_stride: 16}
  bottleneck_args: {rates: [1, 3, 5, 7]}
train:
  out_dir: runs/stereo/d2_os16_aspp_1-3-5-7
