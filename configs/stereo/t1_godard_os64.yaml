# Table 1, row 'Stride 64' (Godard et al.'s default: every ResNet block strides): the baseline of Godard et al. [15] at output
# stride 64, no ASPP. Paper: abs rel 0.1120, 15 min/epoch, 6.12 GB, 58.4 M parameters.
# Stage strides 2,2,2,2; where a stride is removed the paper's
# authors just drop it (godard_resnet50 dilate: false).
# Built here it has 55.3 M: at output stride 64 the five-level U-Net skips no stride-32
# feature (see depthstream.models.stereo_encoders), monodepth's six-level decoder does.
base: _base.yaml
name: t1_godard_os64
model:
  encoder_args: {output_stride: 64}
train:
  out_dir: runs/stereo/t1_godard_os64
