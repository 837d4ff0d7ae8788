"""Images as tensors: the one image → tensor converter and the one antialiased resize.

Every layer that turns an RGB image into a network input uses these two functions (the
datasets, the predictors, the streamer, the losses' image pyramids, the endoscopic
evaluation and the report panels), so the numbers a network sees in training and at
inference come from the same arithmetic: ``uint8 / 255`` in the requested dtype, then
bilinear resizing with antialiasing (``torch.nn.functional.interpolate(mode="bilinear",
align_corners=False, antialias=True)``, what torchvision's ``transforms.Resize`` does to a
tensor). monodepth2's data loader (``datasets/mono_dataset.py``) resizes PIL images with
``Image.ANTIALIAS`` instead, a Lanczos filter: close, not equal.
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image
from torch import Tensor
from torch.nn import functional as F

ImageLike = np.ndarray | Image.Image | Tensor


def rgb_array(image: np.ndarray | Image.Image) -> np.ndarray:
    """A PIL image or an ``(H, W)`` grey / ``(H, W, 3)`` RGB / ``(H, W, 4)`` RGBA array as
    an ``(H, W, 3)`` array of the same dtype (grey repeated, alpha dropped)."""
    if isinstance(image, Image.Image):
        image = image.convert("RGB")
    array = np.asarray(image)
    if array.ndim == 2:
        array = np.repeat(array[..., None], 3, axis=2)
    if array.ndim != 3 or array.shape[2] not in (3, 4):
        raise ValueError(f"expected an RGB image of shape (H, W, 3), got {array.shape}.")
    return array[..., :3]


def image_to_tensor(image: ImageLike, dtype: torch.dtype = torch.float32) -> Tensor:
    """An RGB image as a ``(3, H, W)`` tensor of ``dtype`` in [0, 1].

    Accepts a ``(H, W, 3)`` numpy array, a PIL image (converted to RGB) or a ``(3, H, W)``
    tensor; ``uint8`` values are divided by 255 after the cast to ``dtype``, float values are
    only cast (they are taken to be in [0, 1] already); the result never shares memory
    with ``image``.

    Raises:
        ValueError: the image has another shape or type.
    """
    if isinstance(image, Image.Image):
        image = np.asarray(image.convert("RGB"))
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"a numpy image must have shape (H, W, 3), got {image.shape}.")
        array = np.ascontiguousarray(image)
        if not array.flags.writeable:  # e.g. np.asarray of a PIL image: torch wants writable memory
            array = array.copy()
        tensor = torch.from_numpy(array).permute(2, 0, 1)
    elif isinstance(image, Tensor):
        if image.dim() != 3 or image.shape[0] != 3:
            raise ValueError(f"a tensor image must have shape (3, H, W), got {tuple(image.shape)}.")
        tensor = image
    else:
        raise ValueError(
            f"an image must be a numpy array, a PIL image or a tensor, got {type(image).__name__}."
        )
    if tensor.dtype == torch.uint8:
        return tensor.to(dtype) / 255.0
    return tensor.to(dtype, copy=True)  # never a view of the caller's array


def resize_antialiased(images: Tensor, size: tuple[int, int], clamp: bool = False) -> Tensor:
    """``(B, C, H, W)`` images resized to ``size`` ``(h, w)``: bilinear, half-pixel centres,
    antialiased when shrinking; returned as they are (the same object) when already at ``size``.

    ``clamp=True`` clips the resized values to [0, 1] (images in [0, 1] stay in range under
    rounding).
    """
    if tuple(images.shape[-2:]) == tuple(size):
        return images
    out = F.interpolate(images, size=tuple(size), mode="bilinear", align_corners=False, antialias=True)
    return out.clamp_(0.0, 1.0) if clamp else out
