# Table 1, row 'Stride 8': the baseline of Godard et al. [15] at output
# stride 8, no ASPP. Paper: abs rel 0.1068, 43 min/epoch, 10.61 GB, 58.4 M parameters.
# Stage strides 1,2,1,1; where a stride is removed the paper's
# authors just drop it (godard_resnet50 dilate: false).
base: _base.yaml
name: t1_godard_os8
model:
  encoder_args: {output_stride: 8}
train:
  out_dir: runs/stereo/t1_godard_os8
