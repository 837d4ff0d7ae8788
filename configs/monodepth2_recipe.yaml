# The CPU recipe of docs/monocular.md (issue 17): configs/monodepth2_small.yaml (ResNet-18
# depth and pose nets from scratch, 64x160, batch 4) on a larger renderer tree
# (8 sequences x 32 frames, 180 training frames), Adam 1e-4 dropped x0.1 at 3/4 of the
# epochs (monodepth2's 15 of 20), best.pt picked on the validation GT's abs_rel.
base: monodepth2_small.yaml
name: monodepth2_recipe
optim:
  lr: 1.0e-4
  schedule: step
  step_start: 21
  step_size: none
  lr_decay: 0.1
train:
  epochs: 28
  batch_size: 4
  out_dir: runs/monodepth2_recipe
