"""The sample dictionary every dataset returns (the contract between data and the rest).

Keys (all tensors float32 unless said; ``H, W`` = the configured training resolution):

==================  ===============  ==========================================================
key                 shape            meaning
==================  ===============  ==========================================================
``image``           (3, H, W)        target frame in [0, 1] (the left view for stereo data)
``K``               (3, 3)           intrinsics of ``image`` at (H, W)
``depth``           (1, H, W)        ground-truth depth at (H, W), 0 = invalid (nearest resize)
``depth_full``      (1, H0, W0)      ground truth at the native resolution (evaluation only)
``image_right``     (3, H, W)        the other stereo view (stereo data; for side ``r`` the left view)
``depth_right``     (1, H, W)        ground truth of the other view when the layout has it
``T_right_left``    (4, 4)           maps target-camera points to the other camera (stereo data)
``baseline``        ()               stereo baseline in metres (stereo data)
``context``         (N, 3, H, W)     frames at ``frame_offsets`` other than 0, in that order
``T_world_cam``     (4, 4)           camera-to-world pose of ``image`` when known
``context_poses``   (N, 4, 4)        camera-to-world poses of the context frames when known
``sequence``        str              sequence name, e.g. ``2011_09_26/2011_09_26_drive_0001_sync``
``frame_index``     int              index of the frame inside its sequence
==================  ===============  ==========================================================

When photometric augmentation is applied, the un-jittered (but flipped) images are kept
under ``image_raw``, ``context_raw`` and ``image_right_raw``: monodepth2 computes its
photometric losses on those and feeds the jittered ones to the networks.

A clip sample (``sequence_length = T > 1``) has the same keys with a leading ``T``
dimension on every tensor, and ``frame_index`` as a list of ``T`` ints.
Images are augmented identically across a clip and across a stereo pair.
"""

IMAGE = "image"
INTRINSICS = "K"
DEPTH = "depth"
DEPTH_FULL = "depth_full"
IMAGE_RIGHT = "image_right"
T_RIGHT_LEFT = "T_right_left"
BASELINE = "baseline"
CONTEXT = "context"
POSE = "T_world_cam"
CONTEXT_POSES = "context_poses"
DEPTH_RIGHT = "depth_right"
IMAGE_RAW = "image_raw"
CONTEXT_RAW = "context_raw"
IMAGE_RIGHT_RAW = "image_right_raw"
SEQUENCE = "sequence"
FRAME_INDEX = "frame_index"
