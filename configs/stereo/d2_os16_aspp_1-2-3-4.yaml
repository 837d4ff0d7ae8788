# Table D.2, row 'Output-stride 16, ASPP 1-2-3-4': ASPP after the encoder with modules
# [1, 2, 3, 4] (a 1x1 module, then 3x3 modules with those atrous rates, + image pooling).
# Paper: abs_rel 0.1038, sq_rel 0.9571, rmse 5.351, log_rmse 0.187, a1 0.867, a2 0.956, a3 0.980; 58.4 M parameters.
base: _aspp.yaml
name: d2_os16_aspp_1-2-3-4
model:
  encoder_args: {output_stride: 16}
  bottleneck_args: {rates: [1, 2, 3, 4]}
train:
  out_dir: runs/stereo/d2_os16_aspp_1-2-3-4
