# Table 1, row "convGRU + weights + mod. 3 + ELU": ConvGRU (eq. 4, Ballas et al. 2015) between encoder and decoder;
# mod. 3 (eqs. 9-12): two layers, attention over the layer-1 states of the
# last k = 3 frames, the decoder gets H2_t ⊕ u_t; 256 channels per layer, so H2_t ⊕ u_t is
# 512 wide like the baseline decoder's input.
# ELU replaces tanh as the candidate activation of the ConvGRU (Table 1, last row).
# "+ weights": encoder and decoder start from the baseline row's checkpoint
# (model.init_from; preload_weights copies them exactly, the recurrent block starts fresh).
# benchmarks/recurrent_table1.py overrides init_from with the baseline it trained itself.
# hidden_channels 256: the paper does not give the width; this keeps the decoder input at
# 512 channels in every row, so "+ weights" preloads the complete baseline decoder; for
# attention it also cuts the recurrent block's cost by about 3x (two 512-channel layers:
# +43-46% per frame over the baseline; benchmarks/recurrent_speed.py, docs/recurrent.md).
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convgru_weights_mod3_elu
model:
  init_from: runs/recurrent/baseline/best.pt
  bottleneck_args:
    cell: convgru
    modification: attention
    hidden_channels: 256
    num_layers: 2
    attention_k: 3
    activation: elu
train:
  out_dir: runs/recurrent/convgru_weights_mod3_elu
