# Shared training setup of every row of "Unsupervised Monocular Depth Estimation Using
# Atrous Convolutions" (Tables 1, 2, D.1-D.5); not a table row itself. Section 4 and
# Godard et al. 2017 (monodepth), which the paper follows:
#   * Godard et al.'s BN-free ResNet-50 encoder (section 4.1), trained from scratch, and a
#     U-Net decoder with nearest-neighbour upsampling predicting left + right disparities
#     (0.3 * sigmoid of the image width) at 4 scales;
#   * loss eq. 1 with monodepth's weights: appearance 1 (SSIM share 0.85), smoothness 0.1,
#     left-right consistency 1;
#   * 512x256 input; augmentation: flip + swap of the views (p = 0.5), gamma [0.8, 1.2],
#     brightness [0.5, 2.0], colour shifts [0.8, 1.2] (p = 0.5), no other colour jitter;
#   * Adam (0.9, 0.999, eps 1e-8), 50 epochs, lr constant for 30 epochs then halved every 10.
#     Learning-rate rule (section 4): lr = 1e-4 * batch_size / 8, i.e. 2e-4 at the paper's
#     batch 16; change optim.lr with train.batch_size (batch 8: 1e-4, batch 32: 4e-4).
# The data are KITTI raw stereo pairs (image_02 + image_03 + calib; Godard's 29000-image
# train / 1159-image val split files in <root>/splits) and the tests run on the KITTI
# stereo 2015 tree: `depthstream evaluate --format kitti_stereo2015` (disparity GT -> depth
# with each image's focal length and baseline, capped at 80 m, no crop).
# data.depth_source velodyne only gives validation metrics; training uses no ground truth.
name: stereo_base
data:
  format: kitti_raw
  root: data/kitti
  height: 256
  width: 512
  depth_source: velodyne
  stereo: true
  frame_offsets: [0]
  sequence_length: 1
  num_workers: 4
  augment:
    enabled: true
    flip_prob: 0.5
    brightness: 0.0
    contrast: 0.0
    saturation: 0.0
    hue: 0.0
    jitter_prob: 0.0
    gamma: [0.8, 1.2]
    brightness_scale: [0.5, 2.0]
    color_shift: [0.8, 1.2]
    stereo_photometric_prob: 0.5
model:
  encoder: godard_resnet50
  encoder_args: {output_stride: 64}
  pretrained: none
  bottleneck: identity
  bottleneck_args: {}
  decoder: unet
  # monodepth's decoder widths (iconv 512 ... 32): with 2048 encoder channels this gives
  # Godard's 58.4 M parameters; the ASPP rows use the narrower default [16 ... 256]
  decoder_args: {num_output_channels: 2, upsample_mode: nearest, channels: [32, 64, 128, 256, 512]}
  num_scales: 4
objective:
  name: stereo
  ssim_weight: 0.85
  appearance_weight: 1.0
  smoothness_weight: 0.1
  lr_consistency_weight: 1.0
  disparity_scale: 0.3
optim:
  lr: 2.0e-4
  betas: [0.9, 0.999]
  eps: 1.0e-8
  schedule: step
  step_start: 30
  step_size: 10
  lr_decay: 0.5
train:
  epochs: 50
  batch_size: 16
  out_dir: runs/stereo/base
eval:
  min_depth: 1.0e-3
  max_depth: 80.0
  crop: none
  median_scaling: false
  split: test
