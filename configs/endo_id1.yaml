# Table 5 (and Tables 6, 7) row ID 1, the baseline: no attention module and no inter-layer
# loss ("directly computing the loss only on the last layer": one decoder output, k = 1).
# Everything else as endo_full.yaml (motion, appearance and correspondence modules kept).
base: endo_full.yaml
name: endo_id1
model:
  encoder_args: {attention: false}
  num_scales: 1
objective:
  level_weights: [1.0]
train:
  out_dir: runs/endo_id1
