# CPU recipe for the endoscopic full model (issue 17), second version: configs/endo_recipe_cpu.yaml
# (ID 4 at 64x96, batch 4, Adam 1e-4, augmentation off) with two changes, both measured in
# docs/endoscopy.md ("The full model (ID 4)"):
# * AF-SfMLearner's 4 decoder levels (scales 0-3, k_i = 1/4) instead of the paper's n = 5: at
#   64x96 the paper's fifth level is 4x6 pixels and its appearance-flow head starts (default
#   conv init) and stays saturated (|A_δ| 0.63 -> 0.76 in 10 steps), so that level's calibrated
#   target is a blank image whose clamp passes no gradient, while it takes a 0.2 share of the
#   depth and pose gradient; at the paper's 256x320 the fifth level is 16x20.
# * the paper's schedule shape (configs/endo_full.yaml: x0.1 after 10 epochs), 16 epochs.
base: endo_recipe_cpu.yaml
name: endo_recipe_cpu4
model:
  num_scales: 4
objective:
  level_weights: []
optim:
  schedule: step
train:
  epochs: 16
  out_dir: runs/endo_recipe_cpu4
