# Table 1, row "convGRU": ConvGRU (eq. 4, Ballas et al. 2015) between encoder and decoder;
# the decoder gets H_t (eqs. 6-7); one layer of 512 channels, the width of the encoder output.
# Trained end to end from scratch (no preloaded weights).
# Stage 2 of the training strategy: see _clips.yaml.
base: _clips.yaml
name: recurrent_convgru
model:
  bottleneck_args:
    cell: convgru
    modification: none
    hidden_channels: 512
    num_layers: 1
train:
  out_dir: runs/recurrent/convgru
