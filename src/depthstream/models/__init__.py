"""depthstream.models: the depth network's parts, by name and by class.

Encoders, bottlenecks and decoders register themselves in :mod:`depthstream.models.registry`
so that configs can name them; :func:`build_depth_net` assembles a :class:`DepthNet` from a
:class:`~depthstream.config.ModelConfig`.
"""

from depthstream.models.decoders import Conv3x3, ConvBlock, DepthDecoder
from depthstream.models.depth_net import (
    DepthNet,
    InferenceRunner,
    build_depth_net,
    cast_weights_for_autocast,
    optimize_for_inference,
)
from depthstream.models.encoders import ResnetEncoder, imagenet_weights_path, resolve_pretrained

__all__ = [
    "Conv3x3",
    "ConvBlock",
    "DepthDecoder",
    "DepthNet",
    "InferenceRunner",
    "ResnetEncoder",
    "build_depth_net",
    "cast_weights_for_autocast",
    "imagenet_weights_path",
    "optimize_for_inference",
    "resolve_pretrained",
]
