# Table D.5, row 'Output-stride 64, atrous rates 1-2-1-2': the main (3x3, strided) convolution
# of ResNet blocks 1-4 dilated by [1, 2, 1, 2] (Figure A.2). Paper: abs_rel 0.1135, sq_rel 1.1240, rmse 5.675, log_rmse 0.200, a1 0.851, a2 0.947, a3 0.980; 58.4 M parameters.
# The rows keep the 1-1-1-1 ASPP after the encoder: the row 'output stride 16, 1-1-1-1' has
# exactly the numbers of Table D.2's 'output stride 16, ASPP 1-1-1-1'.
# At output stride 64 the pyramid and the decoder have six levels (monodepth's; decoder
# widths 8 ... 256 from _aspp.yaml's 16 ... 256): 58.5 M, the paper gives 58.4 M.
base: _aspp.yaml
name: d5_os64_rates_1-2-1-2
model:
  encoder_args: {output_stride: 64, block_rates: [1, 2, 1, 2]}
train:
  out_dir: runs/stereo/d5_os64_rates_1-2-1-2
