# Table 1, row "convGRU + weights + mod. 1": ConvGRU (eq. 4, Ballas et al. 2015) between encoder and decoder;
# mod. 1 (eq. 8, g = concatenation): the decoder gets H_t ⊕ H_{t-1}; one layer of 256
# channels, so the concatenation is 512 wide like the baseline decoder's input.
# "+ weights": encoder and decoder start from the baseline row's checkpoint
# (model.init_from; preload_weights copies them exactly, the recurrent block starts fresh).
# benchmarks/recurrent_table1.py overrides init_from with the baseline it trained itself.
# hidden_channels 256: the paper does not give the width; this keeps the decoder input at
# 512 channels in every row, so "+ weights" preloads the complete baseline decoder; for
# attention it also cuts the recurrent block's cost by about 3x (two 512-channel layers:
# +43-46% per frame over the baseline; benchmarks/recurrent_speed.py, docs/recurrent.md).
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convgru_weights_mod1
model:
  init_from: runs/recurrent/baseline/best.pt
  bottleneck_args:
    cell: convgru
    modification: concat
    hidden_channels: 256
    num_layers: 1
train:
  out_dir: runs/recurrent/convgru_weights_mod1
