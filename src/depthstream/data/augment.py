"""Training augmentation that stays consistent across a stereo pair, context frames and a clip.

Applied to a sample dict (keys of :mod:`depthstream.data.sample`) after resizing. One set of
random parameters (:class:`AugmentParams`) is drawn per sample — per *clip* for
:class:`~depthstream.data.sequences.ClipDataset` — and applied identically to every image in
it: the target, its context frames, the other stereo view and every frame of a clip.

What it does, in this order:

1. **Horizontal flip** with probability ``flip_prob`` (the recurrent paper: "color and depths
   are both horizontally flipped with a 50% chance"). Images, context frames and GT depth
   flip together; intrinsics become ``cx' = W - 1 - cx`` (skew negated); poses and the
   stereo transform are mirrored, ``T' = M T M`` with ``M = diag(-1, 1, 1, 1)``, so every
   geometric relation of the sample stays exact in the mirrored world.

   *Stereo* (Godard et al. 2017, ``monodepth_dataloader.py``): a flipped left image is the
   right image of the mirrored world, so the views are **swapped** — the new target is the
   flipped right image and the new ``image_right`` the flipped left one, with
   ``T_right_left' = M · T_right_left⁻¹ · M`` (for a rectified rig: the same transform), and
   the GT depth swapped with ``depth_right`` (the other view's GT; all-invalid zeros when the
   sample does not carry it). Samples that also hold ``context`` frames are flipped *without*
   swapping (monodepth2's choice for mono+stereo training: the context frames belong to the
   target camera), and then ``T_right_left' = M T_right_left M`` (the other view now lies to
   the left). ``depth_full`` (evaluation GT) is never augmented: datasets refuse to combine it
   with an augmenter.
2. **Colour jitter** (monodepth2 / the recurrent paper): brightness, contrast, saturation
   factors uniform in ``[max(0, 1 - x), 1 + x]`` and a hue shift uniform in ``[-h, h]``,
   applied in a random order like ``torchvision.transforms.ColorJitter`` with
   ``torchvision.transforms.v2.functional.adjust_*``, with probability ``jitter_prob``
   (monodepth2 applies it to half the samples: ``do_color_aug = random.random() > 0.5``).
3. **Stereo photometric augmentation** (Godard et al. 2017 ``augment_image_pair``; the stereo
   paper: gamma [0.8, 1.2], brightness [0.5, 2.0], colour shifts [0.8, 1.2]) with
   probability ``stereo_photometric_prob`` (Godard: 0.5), when any of its ranges is not
   ``[1, 1]``: ``clip(image ** gamma · brightness · colour[c], 0, 1)``.

Unaugmented copies. Monodepth2 feeds the colour-augmented image to the network only and
computes photometric losses on the unaugmented one; Godard et al. 2017 compute them on the
augmented pair. So whenever photometric augmentation is configured, the flipped but
colour-unaugmented images are kept under ``image_raw``, ``context_raw`` and
``image_right_raw`` (on every sample, jittered or not, so batches have one key set), and each
objective picks what its source does.

Randomness comes only from a ``torch.Generator``: datasets pass one seeded from
``(seed, epoch, index)`` (:meth:`Augmenter.generator_for`), so a sample's augmentation does
not depend on the number of DataLoader workers and a resumed run repeats it exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchvision.transforms.v2 import functional as TF

from depthstream.data import sample as S
from depthstream.geometry import invert_transform

IMAGE_RAW = "image_raw"
CONTEXT_RAW = "context_raw"
IMAGE_RIGHT_RAW = "image_right_raw"
DEPTH_RIGHT = "depth_right"

_PHOTOMETRIC_KEYS = (S.IMAGE, S.CONTEXT, S.IMAGE_RIGHT)
_RAW_KEYS = {S.IMAGE: IMAGE_RAW, S.CONTEXT: CONTEXT_RAW, S.IMAGE_RIGHT: IMAGE_RIGHT_RAW}
_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


@dataclass(frozen=True)
class AugmentParams:
    """The random draw for one sample (or one whole clip)."""

    flip: bool = False
    jitter: bool = False
    jitter_order: tuple[int, ...] = (0, 1, 2, 3)  # 0 brightness, 1 contrast, 2 saturation, 3 hue
    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0
    stereo_photometric: bool = False
    gamma: float = 1.0
    brightness_scale: float = 1.0
    color_shift: tuple[float, float, float] = (1.0, 1.0, 1.0)


def mirror_transform(T: Tensor) -> Tensor:
    """``M T M`` with ``M = diag(-1, 1, 1, 1)``: a rigid transform seen in the x-mirrored world.

    Args:
        T: ``(..., 4, 4)`` transforms.

    Returns:
        ``(..., 4, 4)`` mirrored transforms (still proper rotations).
    """
    M = _MIRROR.to(dtype=T.dtype, device=T.device)
    return M @ T @ M


def flip_intrinsics(K: Tensor, width: int) -> Tensor:
    """Intrinsics of a horizontally flipped image: ``cx' = W - 1 - cx``, skew negated.

    Args:
        K: ``(..., 3, 3)`` intrinsics.
        width: image width ``W`` in pixels.
    """
    K = K.clone()
    K[..., 0, 2] = (width - 1) - K[..., 0, 2]
    K[..., 0, 1] = -K[..., 0, 1]
    return K


def _range(values: Any, name: str) -> tuple[float, float]:
    vals = tuple(float(v) for v in values)
    if vals == (0.0, 0.0):  # AugmentConfig: "0 disables each"
        return (1.0, 1.0)
    if len(vals) != 2 or not (0 < vals[0] <= vals[1]):
        raise ValueError(f"{name} must be a range [low, high] with 0 < low <= high, got {list(values)}.")
    return vals  # type: ignore[return-value]


def _active(rng: tuple[float, float]) -> bool:
    return rng != (1.0, 1.0)


class Augmenter:
    """Flips and colour augmentation applied consistently to a sample dict.

    Args:
        flip_prob: probability of a horizontal flip.
        brightness, contrast, saturation: jitter amplitudes ``x`` (factor in ``[1-x, 1+x]``); 0 off.
        hue: hue-shift amplitude in ``[0, 0.5]``; 0 off.
        jitter_prob: probability of applying the colour jitter (monodepth2: 0.5).
        gamma, brightness_scale, color_shift: Godard-style ``[low, high]`` ranges; ``[1, 1]``
            (or ``[0, 0]``) off.
        stereo_photometric_prob: probability of the Godard augmentation (Godard: 0.5).
        swap_stereo: swap left/right views on a flip (Godard); False flips in place.
        keep_raw: keep colour-unaugmented copies (``*_raw`` keys) when photometric
            augmentation is configured.
        seed: seed of the internal generator (used when no generator is passed).
    """

    def __init__(
        self,
        flip_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.1,
        jitter_prob: float = 0.5,
        gamma: tuple[float, float] = (1.0, 1.0),
        brightness_scale: tuple[float, float] = (1.0, 1.0),
        color_shift: tuple[float, float] = (1.0, 1.0),
        stereo_photometric_prob: float = 0.5,
        swap_stereo: bool = True,
        keep_raw: bool = True,
        seed: int = 0,
    ) -> None:
        for name, p in (("flip_prob", flip_prob), ("jitter_prob", jitter_prob),
                        ("stereo_photometric_prob", stereo_photometric_prob)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}.")
        for name, x in (("brightness", brightness), ("contrast", contrast), ("saturation", saturation)):
            if x < 0:
                raise ValueError(f"{name} jitter must be non-negative, got {x}.")
        if not 0.0 <= hue <= 0.5:
            raise ValueError(f"hue jitter must be in [0, 0.5], got {hue}.")
        self.flip_prob = float(flip_prob)
        self.brightness, self.contrast = float(brightness), float(contrast)
        self.saturation, self.hue = float(saturation), float(hue)
        self.jitter_prob = float(jitter_prob)
        self.gamma = _range(gamma, "gamma")
        self.brightness_scale = _range(brightness_scale, "brightness_scale")
        self.color_shift = _range(color_shift, "color_shift")
        self.stereo_photometric_prob = float(stereo_photometric_prob)
        self.swap_stereo = bool(swap_stereo)
        self.keep_raw = bool(keep_raw)
        self.seed = int(seed)
        self._generator = torch.Generator().manual_seed(self.seed)

    @classmethod
    def from_config(cls, cfg: Any, seed: int = 0) -> Augmenter:
        """Build from a :class:`depthstream.config.AugmentConfig` (``cfg.enabled`` is the caller's).

        ``AugmentConfig`` has no field for Godard's brightness multiply, jitter probability or
        Godard probability yet: ``brightness_scale`` / ``jitter_prob`` /
        ``stereo_photometric_prob`` are read when present, else the defaults above.

        Raises:
            ConfigError: a value is out of range; the message names ``data.augment.<field>``.
        """
        from depthstream.config import ConfigError

        kwargs = {
            "flip_prob": cfg.flip_prob,
            "brightness": cfg.brightness,
            "contrast": cfg.contrast,
            "saturation": cfg.saturation,
            "hue": cfg.hue,
            "gamma": tuple(cfg.gamma),
            "color_shift": tuple(cfg.color_shift),
        }
        for optional in ("brightness_scale", "jitter_prob", "stereo_photometric_prob"):
            if hasattr(cfg, optional):
                value = getattr(cfg, optional)
                kwargs[optional] = tuple(value) if isinstance(value, (list, tuple)) else value
        for name, value in kwargs.items():
            try:
                cls(**{name: value})
            except (ValueError, TypeError) as err:
                raise ConfigError(f"config field 'data.augment.{name}' is invalid: {err}") from None
        return cls(**kwargs, seed=seed)

    # ------------------------------------------------------------------ parameters
    @property
    def has_jitter(self) -> bool:
        """Whether colour jitter is configured (some amplitude non-zero and ``jitter_prob > 0``)."""
        amps = (self.brightness, self.contrast, self.saturation, self.hue)
        return self.jitter_prob > 0 and any(a > 0 for a in amps)

    @property
    def has_stereo_photometric(self) -> bool:
        """Whether the Godard photometric augmentation is configured."""
        ranges = (self.gamma, self.brightness_scale, self.color_shift)
        return self.stereo_photometric_prob > 0 and any(_active(r) for r in ranges)

    @property
    def has_photometric(self) -> bool:
        """Whether any colour augmentation is configured (then ``*_raw`` copies are kept)."""
        return self.has_jitter or self.has_stereo_photometric

    def generator_for(self, index: int, epoch: int = 0) -> torch.Generator:
        """A generator seeded from ``(seed, epoch, index)``: reproducible, worker-independent."""
        state = np.random.SeedSequence([self.seed, int(epoch), int(index)]).generate_state(2)
        return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))

    def sample_params(self, generator: torch.Generator | None = None) -> AugmentParams:
        """Draw one :class:`AugmentParams` (the same number of draws whatever is enabled)."""
        g = self._generator if generator is None else generator

        def uniform(lo: float, hi: float) -> float:
            return lo + (hi - lo) * float(torch.rand((), generator=g))

        flip = float(torch.rand((), generator=g)) < self.flip_prob
        jitter = float(torch.rand((), generator=g)) < self.jitter_prob
        order = tuple(int(i) for i in torch.randperm(4, generator=g))
        b = uniform(max(0.0, 1 - self.brightness), 1 + self.brightness)
        c = uniform(max(0.0, 1 - self.contrast), 1 + self.contrast)
        s = uniform(max(0.0, 1 - self.saturation), 1 + self.saturation)
        h = uniform(-self.hue, self.hue)
        stereo_ph = float(torch.rand((), generator=g)) < self.stereo_photometric_prob
        gamma = uniform(*self.gamma)
        bscale = uniform(*self.brightness_scale)
        colors = tuple(uniform(*self.color_shift) for _ in range(3))
        return AugmentParams(
            flip=flip,
            jitter=jitter and self.has_jitter,
            jitter_order=order,
            brightness=b,
            contrast=c,
            saturation=s,
            hue=h,
            stereo_photometric=stereo_ph and self.has_stereo_photometric,
            gamma=gamma,
            brightness_scale=bscale,
            color_shift=colors,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ application
    def __call__(self, sample: dict[str, Any], generator: torch.Generator | None = None) -> dict[str, Any]:
        """Augment one sample with freshly drawn parameters (see :meth:`apply`)."""
        return self.apply(sample, self.sample_params(generator))

    def apply(self, sample: dict[str, Any], params: AugmentParams) -> dict[str, Any]:
        """Apply ``params`` to a single-frame sample dict; returns a new dict (inputs untouched).

        Shapes as in :mod:`depthstream.data.sample`: ``image`` ``(3, H, W)``, ``context``
        ``(N, 3, H, W)``, ``depth`` ``(1, H, W)``, ``K`` ``(3, 3)``, poses ``(4, 4)``.
        """
        if S.DEPTH_FULL in sample:
            raise ValueError("'depth_full' is evaluation ground truth and must not be augmented.")
        out = dict(sample)
        if params.flip:
            out = self._flip(out)
        if self.keep_raw and self.has_photometric:
            for key in _PHOTOMETRIC_KEYS:
                if key in out:
                    out[_RAW_KEYS[key]] = out[key]
        if params.jitter:
            for key in _PHOTOMETRIC_KEYS:
                if key in out:
                    out[key] = color_jitter(out[key], params)
        if params.stereo_photometric:
            for key in _PHOTOMETRIC_KEYS:
                if key in out:
                    out[key] = stereo_photometric(out[key], params)
        return out

    def _flip(self, s: dict[str, Any]) -> dict[str, Any]:
        width = s[S.IMAGE].shape[-1]
        swap = self.swap_stereo and S.IMAGE_RIGHT in s and S.CONTEXT not in s
        for key in (S.IMAGE, S.CONTEXT, S.IMAGE_RIGHT, S.DEPTH, DEPTH_RIGHT):
            if key in s:
                s[key] = torch.flip(s[key], dims=[-1])
        if S.INTRINSICS in s:
            s[S.INTRINSICS] = flip_intrinsics(s[S.INTRINSICS], width)
        if swap:
            s[S.IMAGE], s[S.IMAGE_RIGHT] = s[S.IMAGE_RIGHT], s[S.IMAGE]
            if S.DEPTH in s:
                other = s.get(DEPTH_RIGHT, torch.zeros_like(s[S.DEPTH]))
                if DEPTH_RIGHT in s:
                    s[DEPTH_RIGHT] = s[S.DEPTH]
                s[S.DEPTH] = other
            T_rl = s[S.T_RIGHT_LEFT]
            T_lr = invert_transform(T_rl.unsqueeze(0))[0]
            if S.POSE in s:  # the new target is the (mirrored) other camera
                s[S.POSE] = mirror_transform(s[S.POSE] @ T_lr)
            s[S.T_RIGHT_LEFT] = mirror_transform(T_lr)
        else:
            for key in (S.T_RIGHT_LEFT, S.POSE, S.CONTEXT_POSES):
                if key in s:
                    s[key] = mirror_transform(s[key])
        return s


def color_jitter(images: Tensor, params: AugmentParams) -> Tensor:
    """Brightness / contrast / saturation / hue adjustment in ``params.jitter_order``.

    Uses ``torchvision.transforms.v2.functional.adjust_*`` (as ``ColorJitter`` does); each image
    of a ``(..., 3, H, W)`` batch is adjusted on its own with the same factors.
    """
    for op in params.jitter_order:
        if op == 0 and params.brightness != 1.0:
            images = TF.adjust_brightness(images, params.brightness)
        elif op == 1 and params.contrast != 1.0:
            images = TF.adjust_contrast(images, params.contrast)
        elif op == 2 and params.saturation != 1.0:
            images = TF.adjust_saturation(images, params.saturation)
        elif op == 3 and params.hue != 0.0:
            images = TF.adjust_hue(images, params.hue)
    return images


def stereo_photometric(images: Tensor, params: AugmentParams) -> Tensor:
    """Godard et al. (2017) ``augment_image_pair``: ``clip(x^γ · b · c_ch, 0, 1)`` on ``(..., 3, H, W)``."""
    colors = torch.tensor(params.color_shift, dtype=images.dtype, device=images.device).view(3, 1, 1)
    out = images.clamp(min=0) ** params.gamma * params.brightness_scale * colors
    return out.clamp(0.0, 1.0)
