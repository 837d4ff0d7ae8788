# Table D.4, row 'ASPP 1-6-12-18': an ASPP with modules [1, 6, 12, 18] between ResNet blocks 1 and 2
# (Figure A.1; 256 channels in and out), on top of the output-stride-32 model with the usual
# 1-1-1-1 ASPP after the encoder. Paper: abs_rel 0.1108, sq_rel 1.1424, rmse 5.615, log_rmse 0.197, a1 0.858, a2 0.947, a3 0.980; 60.7 M parameters.
# The table says output stride 32; section 4.5's '64x32 ... output stride of 8' for block 1's
# output would be output stride 64 -- we follow the table.
base: _aspp.yaml
name: d4_block1_aspp_1-6-12-18
model:
  encoder_args: {output_stride: 32, aspp_after: block1, aspp_args: {rates: [1, 6, 12, 18]}}
train:
  out_dir: runs/stereo/d4_block1_aspp_1-6-12-18
