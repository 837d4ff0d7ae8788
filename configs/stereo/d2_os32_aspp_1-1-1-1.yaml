# Table D.2, row 'Output-stride 32, ASPP 1-1-1-1': ASPP after the encoder with modules
# [1, 1, 1, 1] (a 1x1 module, then 3x3 modules with those atrous rates, + image pooling).
# Paper: abs_rel 0.1021, sq_rel 0.9561, rmse 5.300, log_rmse 0.185, a1 0.870, a2 0.956, a3 0.984; 58.4 M parameters.
# Also Table D.3's row 'ASPP 1-1-1-1' (the same model and numbers).
base: _aspp.yaml
name: d2_os32_aspp_1-1-1-1
model:
  encoder_args: {output_stride: 32}
  bottleneck_args: {rates: [1, 1, 1, 1]}
train:
  out_dir: runs/stereo/d2_os32_aspp_1-1-1-1
