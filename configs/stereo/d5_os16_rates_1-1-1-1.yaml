# Table D.5, row 'Output-stride 16, atrous rates 1-1-1-1': the main (3x3, strided) convolution
# of ResNet blocks 1-4 dilated by [1, 1, 1, 1] (Figure A.2). Paper: abs_rel 0.1007, sq_rel 0.9439, rmse 5.322, log_rmse 0.186, a1 0.871, a2 0.956, a3 0.983; 58.4 M parameters.
# The rows keep the 1-1-1-1 ASPP after the encoder: the row 'output stride 16, 1-1-1-1' has
# exactly the numbers of Table D.2's 'output stride 16, ASPP 1-1-1-1'.
base: d2_os16_aspp_1-1-1-1.yaml
name: d5_os16_rates_1-1-1-1
train:
  out_dir: runs/stereo/d5_os16_rates_1-1-1-1
