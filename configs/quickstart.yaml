# The CPU-sized baseline that `depthstream quickstart` trains on the built-in synthetic
# driving data: the same model and objective as baseline_resnet18.yaml, at 96x320.
base: baseline_resnet18.yaml
name: quickstart
data:
  root: quickstart_out/data
  height: 96
  width: 320
  depth_source: proj_depth
  num_workers: 0
optim:
  lr: 5.0e-4
train:
  epochs: 12
  batch_size: 8
  log_every: 5
  image_every: 50
  out_dir: quickstart_out/run
