"""Compiled CPU kernel of :class:`~depthstream.reconstruction.tsdf.SparseTSDFVolume`'s fusion.

Eager PyTorch fuses a frame into its blocks in about 25 passes over their voxels (project,
clamp, look up, test, average, each a full tensor); this kernel makes one loop over them
with Numba (no-python mode, one thread, no fast-math; the first call compiles it, ~1 s, or
loads it from Numba's on-disk cache, ~0.4 s), doing the very same float32 operations in the same order as the
tensor path (``SparseTSDFVolume._fuse_chunk``), and touching the storage only where a voxel
is observed. It is used on CPU where Numba is
installed; the tensor path stays the reference (and the CUDA path), and the two are tested
equal voxel by voxel.
"""

from __future__ import annotations

import numpy as np

try:  # optional: without Numba the tensor path runs
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without numba
    njit = None


def _fuse_blocks_py(
    store: np.ndarray,
    slots: np.ndarray,
    hc: np.ndarray,
    local: np.ndarray,
    lookup: np.ndarray,
    colors: np.ndarray,
    wp: int,
    u_max: float,
    v_max: float,
    inv_t: float,
    weight: float,
) -> None:
    """Fuse one frame into the blocks ``slots`` ``(M,)`` of ``store`` ``(cap, 5, n)``
    (tsdf, weight, R, G, B), in place.

    Args:
        store: float32 block storage.
        slots: int64 rows of the frame's blocks.
        hc: ``(3, M)`` float32 ``(z·u'', z·v'', z)`` of each block's first voxel.
        local: ``(3, n)`` float32 offsets of a block's voxels in that space.
        lookup: ``((H+2)·(W+2),)`` float32 padded depth, ``-inf`` where there is none.
        colors: ``(3, (H+2)·(W+2))`` float32 padded colour planes, or ``(0, 0)``.
        wp: padded width ``W + 2``.
        u_max, v_max: ``W + 1``, ``H + 1`` (the padded image's last column / row).
        inv_t: ``1 / trunc``.
        weight: the observation's weight.
    """
    n = local.shape[1]
    f32 = np.float32
    u_hi, v_hi, it, w_obs = f32(u_max), f32(v_max), f32(inv_t), f32(weight)
    with_color = colors.shape[0] == 3
    for j in range(slots.shape[0]):
        s = slots[j]
        for i in range(n):
            z = hc[2, j] + local[2, i]
            u = (hc[0, j] + local[0, i]) / z
            v = (hc[1, j] + local[1, i]) / z
            u = min(max(u, f32(0.0)), u_hi)
            v = min(max(v, f32(0.0)), v_hi)
            if not z > 0:  # behind the camera: read the padding
                u, v = f32(0.0), f32(0.0)
            pix = np.int64(np.int32(v)) * wp + np.int64(np.int32(u))
            sdf = (lookup[pix] - z) * it
            if not sdf >= f32(-1.0):
                continue
            obs = min(sdf, f32(1.0))
            w_new = store[s, 1, i] + w_obs
            gain = w_obs / max(w_new, f32(1e-30))
            store[s, 1, i] = w_new
            store[s, 0, i] = _lerp(store[s, 0, i], obs, gain)
            if with_color:
                for k in range(3):
                    store[s, 2 + k, i] = _lerp(store[s, 2 + k, i], colors[k, pix], gain)


def _lerp_py(a, b, t):
    """``a + t (b - a)`` as ``torch.lerp`` computes it (``b - (b - a)(1 - t)`` for
    ``|t| >= ½``)."""
    if abs(t) < 0.5:
        return a + t * (b - a)
    return b - (b - a) * (np.float32(1.0) - t)


if njit is not None:
    _lerp = njit(cache=True, inline="always")(_lerp_py)
    fuse_blocks = njit(cache=True, nogil=True)(_fuse_blocks_py)  # compiled once, cached
else:  # pragma: no cover
    _lerp = _lerp_py
    fuse_blocks = None
