# CPU recipe for the stereo objective (issue 17): a named lighter variant of the paper's
# setup, not a table row. ResNet-18 encoder (output stride 32) instead of Godard's ResNet-50,
# monodepth2's narrow U-Net decoder (two output channels: left and right disparity), 64x192
# input, batch 4, Adam 2e-4 constant; everything else (loss weights, 0.3 sigmoid disparity,
# augmentation) is _base.yaml's. The objective warps with border padding (training/stereo.py:
# monodepth's zero padding collapses the disparity to 0 on the renderer's data).
# docs/stereo.md gives the command and the measured result.
base: stereo/_base.yaml
name: stereo_recipe_resnet18_small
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
  schedule: constant
train:
  epochs: 25
  batch_size: 4
  log_every: 10
  image_every: 1000
  out_dir: runs/stereo_recipe_small
eval:
  crop: none
