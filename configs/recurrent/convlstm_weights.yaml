# Table 1, row "convLSTM + weights": ConvLSTM (eq. 3, the cell of Zhang et al. 2019) between encoder and decoder;
# the decoder gets H_t (eqs. 6-7); one layer of 512 channels, the width of the encoder output.
# "+ weights": encoder and decoder start from the baseline row's checkpoint
# (model.init_from; preload_weights copies them exactly, the recurrent block starts fresh).
# benchmarks/recurrent_table1.py overrides init_from with the baseline it trained itself.
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convlstm_weights
model:
  init_from: runs/recurrent/baseline/best.pt
  bottleneck_args:
    cell: convlstm
    modification: none
    hidden_channels: 512
    num_layers: 1
train:
  out_dir: runs/recurrent/convlstm_weights
