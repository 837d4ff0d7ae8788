# Shared settings of every recurrent row of Table 1 (not a row itself; each row's file
# names it as `base:`). Paper, "Training framework": 10-frame sub-sequences cut from the
# training sequences (data.sequence_length: 10), batch 6 clips, 192x640, 20 epochs, Adam
# 1e-4 with 0.96 exponential decay, masked L1 + 0.001 edge-aware smoothness, the same flip
# and colour jitter on every frame of a clip; evaluation online over complete test
# sequences (`depthstream evaluate CKPT --data ROOT --online`), depth capped at 80 m.
#
# Training strategy, stage 1 (after Vaishakh et al. 2020): the initial hidden state h0 is
# a learnable parameter (learnable_h0: true, h0_trainable: true), one (C, 1, 1) vector per
# state tensor broadcast over the 6x20 bottleneck. Stage 2 continues from the stage-1
# checkpoint with h0 frozen and used at the start of every sequence:
#
#   depthstream train --config configs/recurrent/<row>.yaml \
#       model.init_from=runs/recurrent/<row>/best.pt model.init_parts=[encoder,bottleneck,decoder] \
#       model.bottleneck_args.h0_trainable=false train.out_dir=runs/recurrent/<row>_stage2
#
# (model.init_parts makes init_from copy the recurrent block and its learnt h0 too.)
base: ../baseline_resnet18.yaml
data:
  sequence_length: 10
train:
  batch_size: 6
model:
  bottleneck: recurrent
  bottleneck_args:
    kernel_size: 3
    activation: tanh
    learnable_h0: true
    h0_trainable: true
