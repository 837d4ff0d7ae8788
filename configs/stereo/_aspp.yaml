# Shared setup of the rows with an ASPP block after the encoder (section 3.4): the
# DeepLab v3 ASPP (1x1 module + atrous 3x3 modules + image pooling, projected to 256
# channels) between the encoder and a U-Net decoder of widths [16, 32, 64, 128, 256];
# not a table row itself. With 4 rate-1 modules this is 58.4 M parameters (section 3.4).
base: _base.yaml
name: stereo_aspp_base
model:
  bottleneck: aspp
  bottleneck_args: {rates: [1, 1, 1, 1], out_channels: 256, image_pooling: true}
  decoder_args: {num_output_channels: 2, upsample_mode: nearest, channels: [16, 32, 64, 128, 256]}
