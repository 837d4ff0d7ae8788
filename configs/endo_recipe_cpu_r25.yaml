# CPU recipe for the endoscopic full model (issue 17), third version: configs/endo_recipe_cpu4.yaml
# (ID 4 at 64x96, 4 decoder levels, batch 4, Adam 1e-4 x0.1 after 10 of 16 epochs, augmentation
# off) on renderer data whose endoscope turns less per frame:
#   depthstream synth --scene endoscopy --out data/en6x16r25 --sequences 6 --frames 16 \
#     --height 64 --width 96 --seed 0 --rotation-scale 0.25
# With the default renderer (2.1-3.5 deg per frame) the photometric objective cannot recover the
# rotation even with the renderer's exact depth (benchmarks/endo_pose_probe.py: a free pose from
# the identity stalls at a third of the rotation, photometric error 5x the true motion's); at
# rotation_scale 0.25 (0.6-1.2 deg per frame) it recovers it. docs/endoscopy.md gives the
# measurements, the commands and the result.
base: endo_recipe_cpu4.yaml
name: endo_recipe_cpu_r25
data:
  root: data/en6x16r25
train:
  out_dir: runs/endo_recipe_cpu_r25
