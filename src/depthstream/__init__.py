"""depthstream: dense depth from monocular video, and 3D from depth.

The pieces by name::

    from depthstream import DepthNet, build_depth_net, DepthPredictor, compute_depth_metrics
"""

__version__ = "0.1.0"
