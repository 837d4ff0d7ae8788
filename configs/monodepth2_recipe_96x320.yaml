# The monocular target recipe of docs/monocular.md (issue 17): configs/monodepth2_recipe_floor.yaml
# (20 rendered drives, auto-mask off, lowered depth floor, 12 epochs with the lr drop x0.1 for the
# last 3) at 96x320 instead of 64x160 - monodepth2's 192x640 halved, its aspect ratio. At 64x160
# a point 20-40 m away moves about half a pixel per frame and that band held 30 % of the error.
# Render the tree at this size:
#   depthstream synth --scene driving --out data/md2_23_h96 --sequences 23 --frames 32 \
#       --height 96 --width 320 --seed 0 --no-gray
base: monodepth2_recipe_floor.yaml
name: monodepth2_recipe_96x320
data:
  height: 96
  width: 320
train:
  out_dir: runs/monodepth2_recipe_96x320
