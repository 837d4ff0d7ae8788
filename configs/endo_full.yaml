# Zhang et al. 2023, "Self-supervised neural network-based endoscopic monocular 3D
# reconstruction": the full model ("Ours" of Tables 2-4, row ID 4 of Tables 5-7).
# DepthNet with the spatial attention module (endo_resnet18 + endo decoder), inter-layer
# loss over n = 5 decoder levels with k_i = 0.2 (eq. 12), lambda = (0.1, 0.01, 0.001)
# (eq. 7), alpha = 0.85; motion, appearance and correspondence modules (AF-SfMLearner)
# trained in the paper's two-stage step. 320x256 (W x H) input, batch 4, Adam betas
# (0.9, 0.99), lr 1e-4 scaled by 0.1 after 10 epochs, 20 epochs. Depth in mm (SCARED);
# evaluation with per-frame median scaling and a 150 mm cap, no crop.
# The paper starts from ImageNet weights: set model.pretrained=imagenet (torchvision's cached
# file) or model.pretrained=/path/to/resnet18.pth, and the same for objective.pose_pretrained.
name: endo_full
data:
  format: scared
  root: data/scared_synth
  height: 256
  width: 320
  frame_offsets: [0, -1, 1]
  num_workers: 4
model:
  encoder: endo_resnet18
  encoder_args: {attention: true}
  pretrained: none
  bottleneck: identity
  decoder: endo
  num_scales: 5
  min_depth: 0.1
  max_depth: 150.0
objective:
  name: endoscopic
  ssim_weight: 0.85
  pose_encoder: endo_resnet18
  pose_pretrained: none
  appearance: true
  correspondence: true
  lambdas: [0.1, 0.01, 0.001]
  level_weights: [0.2, 0.2, 0.2, 0.2, 0.2]
  position_smoothness: 0.001
optim:
  lr: 1.0e-4
  betas: [0.9, 0.99]
  schedule: step
  step_start: 10
  step_size: none  # one drop at step_start, none after
  lr_decay: 0.1
train:
  epochs: 20
  batch_size: 4
  out_dir: runs/endo_full
eval:
  min_depth: 0.001
  max_depth: 150.0
  crop: none
  median_scaling: true
