"""Correspondence module: optical flow that registers a source frame onto the target.

The endoscopic paper's "correspondence module" is AF-SfMLearner's ``position`` network
(Shao et al. 2022): a ResNet encoder on ``(source, target)`` concatenated on channels and
the same decoder as the appearance module with a linear 2-channel estimation layer
(initialised near zero: normal weights of std 1e-5, zero bias, so training starts from zero
flow). What the flow means and the operations on it (registration, upsampling, the
occlusion mask of eq. 10) are pure tensor functions in :mod:`depthstream.geometry.flow`.

Channel order is ``(du, dv)`` (depthstream's pixel convention); AF-SfMLearner's
``SpatialTransformer`` stores ``(dv, du)`` — a relabelling the network learns either way.
"""

from __future__ import annotations

from depthstream.models.pose import PairMapNet


class CorrespondenceNet(PairMapNet):
    """Optical flow target → source at ``num_scales`` levels (AF-SfMLearner ``PositionDecoder``)
    of ``(source, target)``, both ``(B, 3, H, W)`` in [0, 1]: ``(B, 2, H / 2^s, W / 2^s)``
    ``(du, dv)`` in full-resolution pixels from each target pixel to its source position,
    finest first. Linear head initialised with std 1e-5 weights and zero bias. Arguments:
    :class:`~depthstream.models.pose.PairMapNet`'s.
    """

    out_channels = 2
    activation = "none"
    head_init_std = 1e-5
