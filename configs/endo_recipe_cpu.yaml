# CPU recipe for the endoscopic full model (issue 17): configs/endo_full.yaml (ID 4: attention,
# inter-layer loss, motion + appearance + correspondence modules, two-stage step) at 64x96
# with batch 4, so that it trains in about half an hour on 2 cores. Learning rate: the
# paper's / AF-SfMLearner's 1e-4 (they drop it x0.1 after 10 of 20 epochs; not here).
# Adam 1e-3 (the first recipe's rate; `optim.lr=1e-3` reproduces it) drives every decoder level but the coarsest to the
# sigmoid's bound (a flat min_depth map) within 20 steps and depth never learns
# (docs/endoscopy.md, "Does it learn?"). Pose pairs and output scale are monodepth2's
# (training/monocular.py). Augmentation off and 15 epochs: its measured run beat the same recipe
# with flips + colour jitter (docs/endoscopy.md).
# The measured run named schedule step from epoch 15 of 15 (the same constant lr).
# docs/endoscopy.md gives the command and the measured result.
base: endo_full.yaml
name: endo_recipe_cpu
data:
  height: 64
  width: 96
  num_workers: 0
  augment:
    enabled: false
optim:
  lr: 1.0e-4
  schedule: constant
train:
  epochs: 15
  batch_size: 4
  log_every: 10
  image_every: 1000
  out_dir: runs/endo_recipe_cpu
