# Table 1, row "convLSTM + weights + mod. 3": ConvLSTM (eq. 3, the cell of Zhang et al. 2019) between encoder and decoder;
# mod. 3 (eqs. 9-12): two layers, attention over the layer-1 states of the
# last k = 3 frames, the decoder gets H2_t ⊕ u_t; 256 channels per layer, so H2_t ⊕ u_t is
# 512 wide like the baseline decoder's input.
# "+ weights": encoder and decoder start from the baseline row's checkpoint
# (model.init_from; preload_weights copies them exactly, the recurrent block starts fresh).
# benchmarks/recurrent_table1.py overrides init_from with the baseline it trained itself.
# hidden_channels 256 (both layers): the paper does not give the widths; 256 is the width
# of the two-state rows (mod. 1), so the decoder input stays 512 channels as in every row and
# "+ weights" preloads the complete baseline decoder. (Session 3 had narrowed layer 1 to 128
# to meet the +15% speed goal; it is back at 256 and the attention itself was made cheaper:
# Table 3 in docs/recurrent.md, benchmarks/recurrent_speed.py.)
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convlstm_weights_mod3
model:
  init_from: runs/recurrent/baseline/best.pt
  bottleneck_args:
    cell: convlstm
    modification: attention
    hidden_channels: 256
    num_layers: 2
    attention_k: 3
train:
  out_dir: runs/recurrent/convlstm_weights_mod3
