# Table 5 (and Tables 6, 7) row ID 2: the attention module, no inter-layer loss (one decoder
# output, k = 1). Everything else as endo_full.yaml.
base: endo_full.yaml
name: endo_id2
model:
  encoder_args: {attention: true}
  num_scales: 1
objective:
  level_weights: [1.0]
train:
  out_dir: runs/endo_id2
