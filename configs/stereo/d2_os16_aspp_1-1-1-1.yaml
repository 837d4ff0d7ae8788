# Table D.2, row 'Output-stride 16, ASPP 1-1-1-1': ASPP after the encoder with modules
# [1, 1, 1, 1] (a 1x1 module, then 3x3 modules with those atrous rates, + image pooling).
# Paper: abs_rel 0.1007, sq_rel 0.9439, rmse 5.322, log_rmse 0.186, a1 0.871, a2 0.956, a3 0.983; 58.4 M parameters.
# Also Table 2's model A before pretraining, and Table D.5's row 'Atrous rates 1-1-1-1'.
base: _aspp.yaml
name: d2_os16_aspp_1-1-1-1
model:
  encoder_args: {output_stride: 16}
  bottleneck_args: {rates: [1, 1, 1, 1]}
train:
  out_dir: runs/stereo/d2_os16_aspp_1-1-1-1
