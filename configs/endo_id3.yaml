# Table 5 (and Tables 6, 7) row ID 3: the inter-layer loss (n = 5 levels, k_i = 0.2), no
# attention module. Everything else as endo_full.yaml.
base: endo_full.yaml
name: endo_id3
model:
  encoder_args: {attention: false}
train:
  out_dir: runs/endo_id3
