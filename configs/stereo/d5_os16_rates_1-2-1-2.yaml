# Table D.5, row 'Output-stride 16, atrous rates 1-2-1-2': the main (3x3, strided) convolution
# of ResNet blocks 1-4 dilated by [1, 2, 1, 2] (Figure A.2). Paper: abs_rel 0.1028, sq_rel 0.9788, rmse 5.360, log_rmse 0.188, a1 0.867, a2 0.954, a3 0.983; 58.4 M parameters.
# The rows keep the 1-1-1-1 ASPP after the encoder: the row 'output stride 16, 1-1-1-1' has
# exactly the numbers of Table D.2's 'output stride 16, ASPP 1-1-1-1'.
base: _aspp.yaml
name: d5_os16_rates_1-2-1-2
model:
  encoder_args: {output_stride: 16, block_rates: [1, 2, 1, 2]}
train:
  out_dir: runs/stereo/d5_os16_rates_1-2-1-2
