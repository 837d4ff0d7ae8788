# "convGRU + weights + mod. 3" with a residual start (not a row of the paper's Table 1; a
# named departure): the decoder gets Z_t + P(H2_t ⊕ u_t) with P a zero-initialised 1x1
# convolution (model.bottleneck_args.residual), instead of H2_t ⊕ u_t (eq. 12). Preloaded
# from the baseline ("+ weights"), the network then starts *as* the baseline: the paper's
# form feeds the preloaded decoder a fresh recurrent block's hidden states (std ~0.08 where
# the baseline decoder learnt ResNet features of std ~2), which the "+ weights" row must
# first re-learn. The paper does not say how its recurrent block is initialised.
base: convgru_weights_mod3.yaml
name: recurrent_convgru_weights_mod3_residual
model:
  bottleneck_args:
    residual: true
train:
  out_dir: runs/recurrent/convgru_weights_mod3_residual
