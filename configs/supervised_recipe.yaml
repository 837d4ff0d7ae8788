# Issue 17's supervised target: the quickstart's model and objective (ResNet-18 U-Net from scratch,
# masked L1 + 0.001 smoothness, 96x320) trained on more rendered drives, under bf16 autocast (AMX
# CPUs) and with a per-epoch lr decay. Data (8 training drives, 1 validation, 1 held-out test, at the
# quickstart's 192x640; the dense proj_depth GT is all this recipe reads, so no LiDAR is simulated):
#   depthstream synth --scene driving --out supervised_recipe_out/data --sequences 10 --frames 40 \
#       --height 192 --width 640 --no-gray --no-velodyne
# The exponential schedule depends only on the epoch index, so a run stopped after k epochs is the
# run of this config with train.epochs=k. Command and measured result: README.md,
# "Supervised: a recipe that reaches the target".
base: quickstart.yaml
name: supervised_recipe
data:
  root: supervised_recipe_out/data
optim:
  lr: 5.0e-4
  schedule: exponential
  lr_decay: 0.85
train:
  epochs: 24
  batch_size: 8
  amp: true
  log_every: 10
  image_every: 200
  out_dir: supervised_recipe_out/run
