# Table 2, row 'Ours (A), output stride 16, ASPP 1-1-1-1'. Paper: abs_rel 0.0927, sq_rel 0.8132, rmse 4.865, log_rmse 0.168, a1 0.888, a2 0.967, a3 0.987; 58.4 M parameters.
# Table 2's models are pretrained on Cityscapes stereo with this config, then fine-tuned on
# KITTI with the same schedule (pretrain with data.format=cityscapes data.root=<Cityscapes>
# train.out_dir=runs/stereo/t2_ours_a_cityscapes, then fine-tune with
# model.init_from=runs/stereo/t2_ours_a_cityscapes/best.pt; docs/stereo.md), and evaluated on KITTI
# stereo 2015 with Godard's flip post-processing (post_process=True of
# depthstream.evaluation.stereo; benchmarks/stereo_tables.py post-processes this table).
base: d2_os16_aspp_1-1-1-1.yaml
name: t2_ours_a
train:
  out_dir: runs/stereo/t2_ours_a
eval:
  post_process: true
