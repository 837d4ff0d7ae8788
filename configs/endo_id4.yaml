# Table 5 (and Tables 6, 7) row ID 4: attention module and inter-layer loss, i.e. the full
# model of endo_full.yaml under the ablation's name.
base: endo_full.yaml
name: endo_id4
train:
  out_dir: runs/endo_id4
