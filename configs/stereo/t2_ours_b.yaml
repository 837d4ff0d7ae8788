# Table 2, row 'Ours (B), output stride 16, ASPP 1 (only the 1x1 module)'. Paper: abs_rel 0.0944, sq_rel 0.8446, rmse 5.011, log_rmse 0.174, a1 0.884, a2 0.963, a3 0.986; 44.1 M parameters.
# Table 2's models are pretrained on Cityscapes stereo with this config, then fine-tuned on
# KITTI with the same schedule (pretrain with data.format=cityscapes data.root=<Cityscapes>
# train.out_dir=runs/stereo/t2_ours_b_cityscapes, then fine-tune with
# model.init_from=runs/stereo/t2_ours_b_cityscapes/best.pt; docs/stereo.md), and evaluated on KITTI
# stereo 2015 with Godard's flip post-processing (post_process=True of
# depthstream.evaluation.stereo; benchmarks/stereo_tables.py post-processes this table).
base: _aspp.yaml
name: t2_ours_b
model:
  encoder_args: {output_stride: 16}
  bottleneck_args: {rates: [1]}
train:
  out_dir: runs/stereo/t2_ours_b
eval:
  post_process: true
