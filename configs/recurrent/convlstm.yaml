# Table 1, row "convLSTM": ConvLSTM (eq. 3, the cell of Zhang et al. 2019) between encoder and decoder;
# the decoder gets H_t (eqs. 6-7); one layer of 512 channels, the width of the encoder output.
# Trained end to end from scratch (no preloaded weights).
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convlstm
model:
  bottleneck_args:
    cell: convlstm
    modification: none
    hidden_channels: 512
    num_layers: 1
train:
  out_dir: runs/recurrent/convlstm
