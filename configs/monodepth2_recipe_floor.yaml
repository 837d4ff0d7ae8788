# configs/monodepth2_recipe_drives20.yaml (20 drives, 12 epochs, lr x0.1 for the last 3) with the
# depth floor moved below the learned scale (a named departure, docs/monocular.md "Lowering the
# depth floor"): min_depth 0.01 / max_depth 10 and the sigmoid heads started at 0.05, so the
# depth starts at 0.196 (the recipe's 0.2, which the pose net's x0.01 output suits) with the
# floor 20x below it instead of 2x.
base: monodepth2_recipe_drives20.yaml
name: monodepth2_recipe_floor
model:
  min_depth: 0.01
  max_depth: 10.0
  decoder_args:
    head_sigmoid_start: 0.05
train:
  out_dir: runs/monodepth2_recipe_floor
