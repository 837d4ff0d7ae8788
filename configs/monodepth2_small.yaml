# A CPU-sized monodepth2 recipe (issue 17): configs/monodepth2_driving.yaml at 64x160,
# batch 4, monodepth2's Adam 1e-4, constant rate, one torch thread.
base: monodepth2_driving.yaml
name: monodepth2_small
data:
  height: 64
  width: 160
  num_workers: 0
optim:
  lr: 1.0e-4
  schedule: constant
train:
  epochs: 40
  batch_size: 4
  out_dir: runs/monodepth2_small
