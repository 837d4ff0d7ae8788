# Table 2, row 'Godard, output stride 64, no ASPP'. Paper: abs_rel 0.0970, sq_rel 0.8960, rmse 5.093, log_rmse 0.176, a1 0.962, a2 0.962, a3 0.986; 58.4 M parameters.
# Table 2's models are pretrained on Cityscapes stereo with this config, then fine-tuned on
# KITTI with the same schedule (pretrain with data.format=cityscapes data.root=<Cityscapes>
# train.out_dir=runs/stereo/t2_godard_os64_cityscapes, then fine-tune with
# model.init_from=runs/stereo/t2_godard_os64_cityscapes/best.pt; docs/stereo.md), and evaluated on KITTI
# stereo 2015 with Godard's flip post-processing (post_process=True of
# depthstream.evaluation.stereo; benchmarks/stereo_tables.py post-processes this table).
# (The paper's a1 0.962 for the first row is probably a misprint of ~0.862.)
base: t1_godard_os64.yaml
name: t2_godard_os64
train:
  out_dir: runs/stereo/t2_godard_os64
eval:
  post_process: true
