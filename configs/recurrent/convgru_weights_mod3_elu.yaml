# Table 1, row "convGRU + weights + mod. 3 + ELU": ConvGRU (eq. 4, Ballas et al. 2015) between encoder and decoder;
# mod. 3 (eqs. 9-12): two layers, attention over the layer-1 states of the
# last k = 3 frames, the decoder gets H2_t ⊕ u_t; layer 2 has 256 channels, so H2_t ⊕ u_t is
# 512 wide like the baseline decoder's input; layer 1 has 128 (it only feeds layer 2 and the
# alignment scores of eq. 10).
# ELU replaces tanh as the candidate activation of the ConvGRU (Table 1, last row).
# "+ weights": encoder and decoder start from the baseline row's checkpoint
# (model.init_from; preload_weights copies them exactly, the recurrent block starts fresh).
# benchmarks/recurrent_table1.py overrides init_from with the baseline it trained itself.
# hidden_channels [128, 256]: the paper does not give the widths. Layer 2 at 256 keeps the
# decoder input at 512 channels in every row, so "+ weights" preloads the complete baseline
# decoder; layer 1 at 128 halves the block's cost again (two 256-channel layers: +2.1
# GFLOPs, +17% per frame with 2 threads; two 512-channel layers: +43-46%; Table 3 in
# docs/recurrent.md, benchmarks/recurrent_speed.py --extra).
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convgru_weights_mod3_elu
model:
  init_from: runs/recurrent/baseline/best.pt
  bottleneck_args:
    cell: convgru
    modification: attention
    hidden_channels: [128, 256]
    num_layers: 2
    attention_k: 3
    activation: elu
train:
  out_dir: runs/recurrent/convgru_weights_mod3_elu
