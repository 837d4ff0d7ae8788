"""Textures for the synthetic scenes: photographs shipped with scikit-image, procedural
noise, and a mip-mapped texture atlas sampled by integer indexing.

Photographs come from :mod:`skimage.data` (``brick``, ``grass``, ``gravel``, ``retina``,
``immunohistochemistry``): these are bundled with scikit-image and load without any
network access. Each is made tileable (histogram-preserving offset blending, Heitz &
Neyret 2018), flattened (its low-frequency illumination divided out) and normalised to
mean 1, so a material colour times the texture gives an albedo with that mean colour.

The atlas is written by hand because no library offers what the renderer needs: a
trilinear (mip-mapped) lookup for *arbitrary* per-pixel texture ids, coordinates and
footprints (``grid_sample`` takes one texture per batch item and no level of detail).
Filtering by the pixel footprint matters: the data tests warp one rendered view into
another, which only reproduces the target if the texture is not aliased. For the same
reason, patterns drawn analytically (lane markings, windows) are box-filtered over the
pixel footprint in closed form (the *filtered pulse train* of Ebert et al., *Texturing &
Modeling*, ch. 2).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import torch
from torch import Tensor

PHOTO_NAMES = ("brick", "grass", "gravel", "retina", "immunohistochemistry")


def make_tileable(image: np.ndarray) -> np.ndarray:
    """Make a square ``(S, S, C)`` image periodic by blending it with its half-period roll.

    Along each axis in turn, ``T = m + (w (A - m) + (1 - w) (roll(A) - m)) / sqrt(w² + (1 - w)²)``
    with ``w = sin²(π x / S)``: at the borders only the rolled copy shows (continuous
    across the wrap), at the centre only the original (hiding the roll's seam). The
    normalisation keeps the contrast of the blend (histogram-preserving blending).
    """
    out = image.astype(np.float64)
    size = out.shape[0]
    w = np.sin(np.pi * (np.arange(size) + 0.5) / size) ** 2
    norm = np.sqrt(w**2 + (1 - w) ** 2)
    for axis in (0, 1):
        mean = out.mean(axis=(0, 1), keepdims=True)
        rolled = np.roll(out, size // 2, axis=axis)
        shape = [1, 1, 1]
        shape[axis] = size
        wa, na = w.reshape(shape), norm.reshape(shape)
        out = mean + (wa * (out - mean) + (1 - wa) * (rolled - mean)) / na
    return out


@cache
def photo_texture(name: str, size: int = 256, crop: float = 1.0) -> np.ndarray:
    """A tileable, illumination-flattened texture from one of scikit-image's bundled photos.

    Args:
        name: one of :data:`PHOTO_NAMES` (a function of :mod:`skimage.data`).
        size: output side length (a power of two).
        crop: fraction of the photo's shorter side kept around its centre (the retina
            photo has a black border, so it is used with ``crop≈0.5``).

    Returns:
        ``(size, size, 3)`` float32 array with per-channel mean 1.
    """
    import skimage.data
    from skimage.filters import gaussian
    from skimage.transform import resize

    if name not in PHOTO_NAMES:
        raise ValueError(f"unknown photo texture {name!r}; choose one of {', '.join(PHOTO_NAMES)}")
    img = np.asarray(getattr(skimage.data, name)(), dtype=np.float64)
    if img.max() > 1.0:
        img = img / 255.0
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    side = int(min(img.shape[:2]) * crop)
    top, left = (img.shape[0] - side) // 2, (img.shape[1] - side) // 2
    img = img[top : top + side, left : left + side]
    img = resize(img, (size, size, 3), anti_aliasing=True)
    # flatten uneven lighting of the photograph: divide by a strongly blurred copy
    low = gaussian(img, sigma=size / 10, channel_axis=-1, mode="wrap")
    img = img / np.maximum(low, 1e-3)
    img = make_tileable(img)
    img = np.clip(img / img.mean(axis=(0, 1), keepdims=True), 0.05, 3.0)
    return img.astype(np.float32)


def fractal_noise(
    size: int, rng: np.random.Generator, beta: float = 2.0, channels: int = 1
) -> np.ndarray:
    """Periodic 1/f^β noise: white noise shaped in the Fourier domain (so it tiles exactly).

    Returns:
        ``(size, size, channels)`` float32 array with zero mean and unit standard deviation.
    """
    white = rng.standard_normal((channels, size, size))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    radius = np.sqrt(fx**2 + fy**2)
    radius[0, 0] = 1.0
    amplitude = radius ** (-beta / 2.0)
    amplitude[0, 0] = 0.0
    noise = np.real(np.fft.ifft2(np.fft.fft2(white) * amplitude))
    noise = (noise - noise.mean(axis=(1, 2), keepdims=True)) / (
        noise.std(axis=(1, 2), keepdims=True) + 1e-12
    )
    return np.moveaxis(noise, 0, -1).astype(np.float32)


def noise_texture(
    size: int, rng: np.random.Generator, contrast: float = 0.25, beta: float = 2.0
) -> np.ndarray:
    """Grey procedural texture ``1 + contrast · noise`` (mean 1), ``(size, size, 3)``."""
    n = fractal_noise(size, rng, beta=beta)
    return np.clip(1.0 + contrast * np.repeat(n, 3, axis=2), 0.05, 3.0).astype(np.float32)


def stripe_texture(
    size: int, rng: np.random.Generator, periods: int = 24, contrast: float = 0.35
) -> np.ndarray:
    """Vertical stripes (bark, siding) perturbed by noise, mean ≈ 1, ``(size, size, 3)``."""
    n = fractal_noise(size, rng, beta=2.5)[..., 0]
    x = np.arange(size)[None, :] / size
    stripes = np.sin(2 * np.pi * (periods * x + 0.15 * n))
    tex = 1.0 + contrast * (0.7 * stripes + 0.5 * fractal_noise(size, rng, beta=1.5)[..., 0])
    return np.clip(np.repeat(tex[..., None], 3, axis=2), 0.05, 3.0).astype(np.float32)


def tile_texture(
    size: int, rng: np.random.Generator, tiles: int = 8, contrast: float = 0.2
) -> np.ndarray:
    """Paving stones: noise plus dark joints on a ``tiles × tiles`` grid (mean ≈ 1)."""
    n = fractal_noise(size, rng, beta=1.8)[..., 0]
    coords = (np.arange(size) + 0.5) * tiles / size
    frac = coords - np.floor(coords)
    joint = np.minimum(frac, 1 - frac) * (size / tiles)  # distance to a joint in texels
    jx, jy = np.meshgrid(joint, joint)
    joints = np.clip(np.minimum(jx, jy) / 1.5, 0.0, 1.0)
    tex = (1.0 + contrast * n) * (0.55 + 0.45 * joints)
    tex = tex / tex.mean()
    return np.clip(np.repeat(tex[..., None], 3, axis=2), 0.05, 3.0).astype(np.float32)


def with_contrast(texture: np.ndarray, contrast: float) -> np.ndarray:
    """``1 + contrast · (texture - 1)``: scale a mean-1 texture's contrast."""
    return np.clip(1.0 + contrast * (texture - 1.0), 0.02, None).astype(np.float32)


class TextureAtlas:
    """Square textures of one power-of-two size ``S`` and their mip maps, packed in one image.

    Level ``l`` (side ``s_l = S / 2^l``, 2×2 box filtered with ``avg_pool2d``) of texture
    ``i`` sits in column block ``l`` at rows ``i · (S + 2)``, surrounded by a one-texel
    border copied from the opposite edge (circular padding), so bilinear filtering wraps
    around. A lookup is then a single :func:`torch.nn.functional.grid_sample` call.
    """

    def __init__(self, textures: list[np.ndarray], device: str | torch.device = "cpu") -> None:
        if not textures:
            raise ValueError("TextureAtlas needs at least one texture")
        size = textures[0].shape[0]
        if size & (size - 1) or any(t.shape != (size, size, 3) for t in textures):
            raise ValueError("all atlas textures must be (S, S, 3) with S a power of two")
        self.size = size
        self.num_textures = len(textures)
        self.levels = int(math.log2(size)) + 1
        level = torch.from_numpy(np.stack(textures)).permute(0, 3, 1, 2).float()  # (T, 3, S, S)
        widths = [(size >> lv) + 2 for lv in range(self.levels)]
        self.height = self.num_textures * (size + 2)
        self.width = sum(widths)
        atlas = torch.zeros(3, self.height, self.width)
        x0 = 0
        self._x_offsets = []
        for lv in range(self.levels):
            padded = torch.nn.functional.pad(level, (1, 1, 1, 1), mode="circular")
            p = padded.shape[-1]
            for i in range(self.num_textures):
                atlas[:, i * (size + 2) : i * (size + 2) + p, x0 : x0 + p] = padded[i]
            self._x_offsets.append(x0 + 1)
            x0 += widths[lv]
            if level.shape[-1] > 1:
                level = torch.nn.functional.avg_pool2d(level, 2)
        self.device = torch.device(device)
        # channels-last: the three channels of a texel share a cache line in grid_sample
        self.image = (
            atlas.unsqueeze(0).to(self.device).contiguous(memory_format=torch.channels_last)
        )
        # sample() computes the block offsets in closed form
        assert all(
            x == 2 * size + 1 - 2 * size / 2**lv + 2 * lv for lv, x in enumerate(self._x_offsets)
        )

    def sample(
        self, tex_id: Tensor, u: Tensor, v: Tensor, lod: Tensor, channels_first: bool = False
    ) -> Tensor:
        """Trilinear (mip-mapped) lookup with wrap-around addressing.

        Args:
            tex_id: ``(N,)`` long texture indices.
            u, v: ``(N,)`` coordinates in level-0 texels (``u`` along the columns, texel
                ``j`` spans ``[j, j + 1)``).
            lod: ``(N,)`` level of detail ``log2(footprint in texels)``; clamped to the pyramid.

            channels_first: return ``(3, N)`` instead.

        Returns:
            ``(N, 3)`` values, bilinear in each of the two nearest levels and linear between them.
        """
        n = u.shape[0]
        S = float(self.size)
        cx, cy = 2.0 / self.width, 2.0 / self.height
        lod = lod.clamp(0.0, self.levels - 1.0)
        l0 = lod.floor()
        w1 = lod - l0
        # grid x of level l's first texel (column block l starts at 2 S (1 - 2^-l) + 2 l):
        # bx(l) = (2 S + 1) cx - 1 - 2 S cx 2^-l + 2 cx l, texel -> grid scales 2^-l (cx, cy);
        # level l0 + 1 has half the scale. At the top level l0 + 1 is past the pyramid, but
        # there w1 = 0, and the border-clamped sample it reads gets weight 0.
        s0 = torch.exp2(l0.neg())
        bx0 = (l0 * (2.0 * cx)).add_((2.0 * S + 1.0) * cx - 1.0).add_(s0, alpha=-2.0 * S * cx)
        bx1 = torch.add(bx0, s0, alpha=S * cx).add_(2.0 * cx)
        # wrap once at level 0 (u mod S), then scale: (u mod S) / 2^l = (u / 2^l) mod (S / 2^l)
        um = u - S * torch.floor(u * (1.0 / S))
        vm = v - S * torch.floor(v * (1.0 / S))
        by = (tex_id.to(u.dtype) * ((S + 2.0) * cy)).add_(cy - 1.0)
        grid = torch.empty(1, 2, n, 2, device=u.device, dtype=u.dtype)
        torch.addcmul(bx0, um, s0, value=cx, out=grid[0, 0, :, 0])
        torch.addcmul(bx1, um, s0, value=0.5 * cx, out=grid[0, 1, :, 0])
        torch.addcmul(by, vm, s0, value=cy, out=grid[0, 0, :, 1])
        torch.addcmul(by, vm, s0, value=0.5 * cy, out=grid[0, 1, :, 1])
        out = torch.nn.functional.grid_sample(
            self.image, grid, mode="bilinear", padding_mode="border", align_corners=False
        )
        out = out[0]  # (3, 2, N)
        out = torch.lerp(out[:, 0], out[:, 1], w1)
        return out if channels_first else out.T


def filtered_box(x: Tensor, lo: float, hi: float, width: Tensor) -> Tensor:
    """Fraction of ``[x - w/2, x + w/2]`` inside ``[lo, hi]``: a box-filtered indicator.

    Args:
        x: ``(N,)`` coordinates.
        lo, hi: the interval.
        width: ``(N,)`` filter width (the pixel footprint, same unit as ``x``).

    Returns:
        ``(N,)`` coverage in ``[0, 1]``.
    """
    w = width.clamp(min=1e-6)
    half = 0.5 * w
    a = (x - half).clamp_(lo, hi)
    return (x + half).clamp_(lo, hi).sub_(a).div_(w)


def filtered_pulse_train(x: Tensor, lo: float, hi: float, width: Tensor) -> Tensor:
    """Box-filtered periodic pulse: 1 on ``[k + lo, k + hi]`` for every integer ``k``.

    Uses the integral ``F(x) = ⌊x⌋ (hi - lo) + clamp(x - ⌊x⌋, lo, hi) - lo`` of the pulse:
    coverage = ``(F(x + w/2) - F(x - w/2)) / w``; it tends to the duty cycle ``hi - lo``
    when the footprint spans many periods.

    Args:
        x: ``(N,)`` coordinates in periods.
        lo, hi: pulse position within a period, ``0 <= lo < hi <= 1``.
        width: ``(N,)`` filter width in periods.
    """
    w = width.clamp(min=1e-6)
    half = 0.5 * w
    b, a = x + half, x - half
    fb, fa = b.floor(), a.floor()
    # F(b) - F(a) = (⌊b⌋ - ⌊a⌋)(hi - lo) + clamp(b - ⌊b⌋) - clamp(a - ⌊a⌋); the -lo cancel
    b.sub_(fb).clamp_(lo, hi)
    a.sub_(fa).clamp_(lo, hi)
    return fb.sub_(fa).mul_(hi - lo).add_(b).sub_(a).div_(w)
