# Table 1, row 'Stride 16': the baseline of Godard et al. [15] at output
# stride 16, no ASPP. Paper: abs rel 0.1041, 29 min/epoch, 8.88 GB, 58.4 M parameters.
# Stage strides 1,2,2,1; where a stride is removed the paper's
# authors just drop it (godard_resnet50 dilate: false).
base: _base.yaml
name: t1_godard_os16
model:
  encoder_args: {output_stride: 16}
train:
  out_dir: runs/stereo/t1_godard_os16
