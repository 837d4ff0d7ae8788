# Table 1, row 'Stride 32': the baseline of Godard et al. [15] at output
# stride 32, no ASPP. Paper: abs rel 0.1048, 29 min/epoch, 8.87 GB, 58.4 M parameters.
# Stage strides 1,2,2,2; where a stride is removed the paper's
# authors just drop it (godard_resnet50 dilate: false).
base: _base.yaml
name: t1_godard_os32
model:
  encoder_args: {output_stride: 32}
train:
  out_dir: runs/stereo/t1_godard_os32
