# CPU recipe for the stereo objective (issue 17), about an hour on an idle 2-core machine:
# a named lighter variant of the paper's setup, not a table row. ResNet-18 encoder (output
# stride 32) instead of Godard's ResNet-50, monodepth2's narrow U-Net decoder (two output
# channels: left and right disparity), batch 4, Adam 2e-4 with monodepth's step schedule
# shape (constant for 60 % of the epochs, then halved every 20 %); loss weights (1, 0.1, 1),
# the 0.3 sigmoid disparity and Godard's augmentation are _base.yaml's. The objective warps
# with border padding (training/stereo.py). Data: `depthstream synth --sequences 12
# --frames 24 --height 64 --width 192 --stereo2015` (220 training pairs).
# docs/stereo.md gives the commands and the measured result.
base: stereo/_base.yaml
name: stereo_recipe_resnet18
data:
  height: 64
  width: 192
  depth_source: proj_depth
  num_workers: 0
model:
  encoder: resnet18
  encoder_args: {output_stride: 32}
  decoder_args: {num_output_channels: 2, upsample_mode: nearest, channels: [16, 32, 64, 128, 256]}
optim:
  lr: 2.0e-4
  schedule: step
  step_start: 24
  step_size: 8
  lr_decay: 0.5
train:
  epochs: 40
  batch_size: 4
  amp: auto
  log_every: 20
  image_every: 100000
  out_dir: runs/stereo_recipe
eval:
  crop: none
