# configs/monodepth2_recipe.yaml with monodepth2's auto-masking off (a departure, named in
# docs/monocular.md: from scratch the auto-mask keeps the pixels that a wrong initial motion
# already explains and the pose net settles there); the per-pixel minimum reprojection stays.
base: monodepth2_recipe.yaml
name: monodepth2_recipe_nomask
objective:
  automasking: false
train:
  out_dir: runs/monodepth2_recipe_nomask
