"""Appearance module: appearance flow for brightness calibration.

The endoscopic paper's "appearance module" is AF-SfMLearner's ``transform`` network (Shao
et al. 2022): a ResNet encoder on the registered source and the target concatenated on
channels (``(I_reg, I_t)``, AF-SfMLearner's ``transform_input``) and the shared decoder
with a 3-channel tanh estimation layer at every level. Its output ``A_δ`` ("appearance
flow") is a per-pixel brightness change in image units, applied to the target by
:func:`depthstream.geometry.brightness.calibrate_brightness` (eq. 10).
"""

from __future__ import annotations

from depthstream.models.pose import PairMapNet


class AppearanceNet(PairMapNet):
    """Appearance flow ``A_δ`` in (-1, 1) at ``num_scales`` levels (AF-SfMLearner ``TransformDecoder``)
    of ``(registered, target)``, both ``(B, 3, H, W)``: ``(B, 3, H / 2^s, W / 2^s)`` maps, finest
    first. Arguments: :class:`~depthstream.models.pose.PairMapNet`'s.
    """

    out_channels = 3
    activation = "tanh"
