# configs/monodepth2_recipe_drives20.yaml with monodepth2's auto-masking back on after a warm-up
# (objective.automask_start_epoch, a named departure, docs/monocular.md): epochs 1-3 train on the
# plain per-pixel minimum reprojection (from scratch the auto-mask keeps the pixels a wrong
# initial motion explains, and the pose net settles there), epochs 4-12 on monodepth2's
# auto-masked loss (eq. 5: pixels that the unwarped source explains better, e.g. cars moving
# with the camera, give no gradient). Everything else is the 20-drive recipe: the first 3
# epochs are the same computation, so a run may resume from that recipe's epoch-3 last.pt.
# Checkpoint rule, fixed before the test drives are scored: last.pt.
base: monodepth2_recipe_drives20.yaml
name: monodepth2_recipe_warmup
objective:
  automasking: true
  automask_start_epoch: 3
train:
  out_dir: runs/monodepth2_recipe_warmup
