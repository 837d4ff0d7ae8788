# Plain monodepth2-style monocular training (Godard et al. 2019, "M" models) on the synthetic
# KITTI raw layout (`depthstream synth --scene driving`): ResNet-18 depth and pose encoders,
# 4-scale U-Net decoder, frames (t-1, t, t+1), per-pixel minimum reprojection with
# auto-masking, SSIM weight 0.85, smoothness 1e-3, 192x640, batch 12, Adam lr 1e-4 dropped
# x0.1 after 15 of 20 epochs; evaluation with per-image median scaling, 80 m cap, Garg crop.
# monodepth2 starts from ImageNet weights: set model.pretrained=imagenet and
# objective.pose_pretrained=imagenet when torchvision's file is cached.
name: monodepth2_driving
data:
  format: kitti_raw
  root: data/kitti_synth
  height: 192
  width: 640
  depth_source: proj_depth
  frame_offsets: [0, -1, 1]
  num_workers: 4
model:
  encoder: resnet18
  pretrained: none
  bottleneck: identity
  decoder: unet
  num_scales: 4
  min_depth: 0.1
  max_depth: 100.0
objective:
  name: monocular
  ssim_weight: 0.85
  smoothness_weight: 0.001
  automasking: true
  pose_encoder: resnet18
  pose_pretrained: none
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  schedule: step
  step_start: 15
  step_size: none  # one drop at step_start, none after
  lr_decay: 0.1
train:
  epochs: 20
  batch_size: 12
  out_dir: runs/monodepth2_driving
eval:
  min_depth: 0.001
  max_depth: 80.0
  crop: garg
  median_scaling: true
