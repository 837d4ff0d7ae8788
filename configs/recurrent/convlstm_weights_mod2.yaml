# Table 1, row "convLSTM + weights + mod. 2": ConvLSTM (eq. 3, the cell of Zhang et al. 2019) between encoder and decoder;
# mod. 2 (eq. 8, g = fusion): the decoder gets 1x1 conv(H_t ⊕ H_{t-1}) (starts as the
# identity on H_t); one layer of 512 channels.
# "+ weights": encoder and decoder start from the baseline row's checkpoint
# (model.init_from; preload_weights copies them exactly, the recurrent block starts fresh).
# benchmarks/recurrent_table1.py overrides init_from with the baseline it trained itself.
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convlstm_weights_mod2
model:
  init_from: runs/recurrent/baseline/best.pt
  bottleneck_args:
    cell: convlstm
    modification: fusion
    hidden_channels: 512
    num_layers: 1
train:
  out_dir: runs/recurrent/convlstm_weights_mod2
