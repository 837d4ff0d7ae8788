# CPU recipe for the endoscopic full model (issue 17): configs/endo_full.yaml (ID 4: attention,
# inter-layer loss, motion + appearance + correspondence modules, two-stage step) at 64x96
# with batch 4 and Adam 1e-3 constant instead of 256x320 and 1e-4 -> 1e-5, so that it learns in
# minutes on 2 cores. Pose pairs and output scale are monodepth2's (training/monocular.py).
# It does not learn: Adam 1e-3 saturates the real networks' disparity at its bound;
# configs/endo_recipe_cpu.yaml (lr 1e-4) is the recipe that learns (docs/endoscopy.md).
base: endo_full.yaml
name: endo_recipe_small
data:
  height: 64
  width: 96
  num_workers: 0
optim:
  lr: 1.0e-3
  schedule: constant
train:
  epochs: 15
  batch_size: 4
  log_every: 10
  image_every: 1000
  out_dir: runs/endo_recipe_small
