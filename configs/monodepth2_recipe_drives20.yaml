# configs/monodepth2_recipe_nomask.yaml (auto-mask off, a named departure) sized for 20
# rendered drives (18 train = 540 frames, 135 steps per epoch): 12 epochs with monodepth2's
# single lr drop x0.1 at 3/4 of them (the last 3 epochs at 1e-5, as monodepth2's last 5 of 20).
# Checkpoint rule, fixed before the test drive is scored: the recipe's model is last.pt,
# monodepth2's protocol (a fixed schedule whose final weights are evaluated: its README
# evaluates models/weights_19 of 20 epochs). best.pt (validation abs_rel, one 30-frame drive)
# is kept and reported beside it; see docs/monocular.md for why the rule is last.pt.
base: monodepth2_recipe_nomask.yaml
name: monodepth2_recipe_drives20
optim:
  step_start: 9
train:
  epochs: 12
  out_dir: runs/monodepth2_recipe_drives20
