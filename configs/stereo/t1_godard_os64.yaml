# Table 1, row 'Stride 64' (Godard et al.'s default: every ResNet block strides): the baseline of Godard et al. [15] at output
# stride 64, no ASPP. Paper: abs rel 0.1120, 15 min/epoch, 6.12 GB, 58.4 M parameters.
# Stage strides 2,2,2,2; where a stride is removed the paper's
# authors just drop it (godard_resnet50 dilate: false).
# At output stride 64 the pyramid and the decoder have monodepth's six levels (skips at
# strides 2-32, decoder widths 16 ... 512 from the base's 32 ... 512): 58.4 M as in the paper.
base: _base.yaml
name: t1_godard_os64
model:
  encoder_args: {output_stride: 64}
train:
  out_dir: runs/stereo/t1_godard_os64
