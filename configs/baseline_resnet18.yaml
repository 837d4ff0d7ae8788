# Per-frame supervised baseline of the recurrent-attention paper ("Baseline" row of Table 1):
# ResNet-18 U-Net, 192x640, batch 24, 20 epochs, Adam lr 1e-4 with 0.96 decay per epoch,
# masked L1 + 0.001 edge-aware smoothness, flip + colour-jitter augmentation.
# The paper uses ImageNet weights: set model.pretrained=imagenet (torchvision's cached file)
# or model.pretrained=/path/to/resnet18.pth.
name: baseline_resnet18
data:
  format: kitti_raw
  root: data/kitti
  height: 192
  width: 640
  depth_source: velodyne
  num_workers: 4
model:
  encoder: resnet18
  pretrained: none
  bottleneck: identity
  decoder: unet
  min_depth: 0.1
  max_depth: 100.0
objective:
  name: supervised
  depth_loss: l1
  smoothness_weight: 0.001
optim:
  lr: 1.0e-4
  schedule: exponential
  lr_decay: 0.96
train:
  epochs: 20
  batch_size: 24
  out_dir: runs/baseline_resnet18
eval:
  max_depth: 80.0
  crop: garg
