# Table 1, row "Baseline": the per-frame ResNet-18 U-Net (no recurrent block), batch 24
# frames, 192x640, 20 epochs. Its best.pt is the checkpoint every "+ weights" row preloads
# (encoder and decoder) through model.init_from.
base: ../baseline_resnet18.yaml
name: recurrent_baseline
train:
  out_dir: runs/recurrent/baseline
