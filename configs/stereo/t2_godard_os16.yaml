# Table 2, row 'Godard, output stride 16, no ASPP'. Paper: abs_rel 0.0955, sq_rel 0.8752, rmse 4.937, log_rmse 0.174, a1 0.881, a2 0.961, a3 0.984; 58.4 M parameters.
# Table 2's models are pretrained on Cityscapes stereo with this config, then fine-tuned on
# KITTI with the same schedule (pretrain with data.format=cityscapes data.root=<Cityscapes>
# train.out_dir=runs/stereo/t2_godard_os16_cityscapes, then fine-tune with
# model.init_from=runs/stereo/t2_godard_os16_cityscapes/best.pt; docs/stereo.md), and evaluated on KITTI
# stereo 2015 with Godard's flip post-processing (post_process=True of
# depthstream.evaluation.stereo; benchmarks/stereo_tables.py post-processes this table).
base: t1_godard_os16.yaml
name: t2_godard_os16
train:
  out_dir: runs/stereo/t2_godard_os16
eval:
  post_process: true
