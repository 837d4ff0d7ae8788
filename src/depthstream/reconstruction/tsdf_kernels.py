"""Compiled CPU kernels of the TSDF fusion (:mod:`~depthstream.reconstruction.tsdf`).

Eager PyTorch fuses a frame in some forty tensor operations (back-project, bound, mark,
dilate, look up, then project, clamp, look up, test, average, each a full tensor); on CPU
these kernels do the whole frame in three compiled loops with Numba (no-python mode, one
thread, no fast-math; the first call compiles them, ~12 s on the loaded 2-core dev
machine, or loads them from Numba's on-disk cache, ~1.4 s):

* :func:`pixel_block_bounds` back-projects every ``stride``-th valid pixel into block
  units and writes the first and last block of each point's ``± trunc`` box (one pass over
  the pixels, no ``(N, 3)`` tensors; :func:`point_block_bounds` does the same for given
  points), and :func:`boxes_to_blocks` marks those boxes in a bitmap over the frame's box
  of blocks and reads the marked blocks back in key order;
* :func:`find_keys` / :func:`merge_keys` look blocks up in, and insert them into, the
  sorted block-key index (binary search, one merge);
* :func:`fuse_blocks` fuses the frame into every voxel of its blocks reading the depth and
  colour images directly (no padded copies), with the very same float32 operations in the
  same order as the tensor path (:func:`~depthstream.reconstruction.tsdf.fuse_rows`),
  touching the storage only where a voxel is observed.

The tensor path stays the reference (and the CUDA / no-Numba path); the two are tested
equal voxel by voxel.
"""

from __future__ import annotations

import numpy as np

try:  # optional: without Numba the tensor path runs
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without numba
    njit = None


def _write_box(x0, y0, z0, x1, y1, z1, lo, hi, k, bounds):
    """Write the box of blocks ``(x0, y0, z0) .. (x1, y1, z1)`` as box ``k`` of ``lo`` /
    ``hi`` ``(P, 3)`` unless it equals box ``k - 1``, widen ``bounds`` ``(6,)`` and return
    the number of boxes written."""
    if k > 0 and (
        lo[k - 1, 0] == x0 and lo[k - 1, 1] == y0 and lo[k - 1, 2] == z0
        and hi[k - 1, 0] == x1 and hi[k - 1, 1] == y1 and hi[k - 1, 2] == z1
    ):  # fmt: skip
        return k  # neighbouring pixels mostly share their box
    lo[k, 0], lo[k, 1], lo[k, 2] = x0, y0, z0
    hi[k, 0], hi[k, 1], hi[k, 2] = x1, y1, z1
    bounds[0], bounds[1], bounds[2] = min(bounds[0], x0), min(bounds[1], y0), min(bounds[2], z0)
    bounds[3], bounds[4], bounds[5] = max(bounds[3], x1), max(bounds[4], y1), max(bounds[5], z1)
    return k + 1


def _pixel_block_bounds_py(depth, stride, rays, M, t, a, c, lo, hi, bounds):
    """Back-project every ``stride``-th valid pixel of ``depth`` into block units,
    ``q = t + (M · ray) · d``, and write its box of blocks, first block ``ceil(q - a)`` and
    last ``floor(q + c)`` per axis (float32, as the tensor path), into ``lo`` / ``hi``.
    Each image row is computed in a branch-free (vectorised) loop, then its boxes are
    written (:func:`_write_box`).

    Args:
        depth: ``(H, W)`` float32 z-depth; pixels not finite and ``> 0`` are skipped.
        stride: pixel subsampling along each axis.
        rays: ``(3, P)`` float32 ``K⁻¹ (u, v, 1)`` of the strided pixels, row-major.
        M, t: ``(3, 3)`` and ``(3,)`` float32 camera-to-lattice rotation and translation
            (in block units).
        a, c: float32 offsets of the first / last block (see the caller).
        lo, hi: ``(P, 3)`` float32 outputs; bounds: ``(6,)`` float64 ``(min lo, max hi)``,
            set to ``(+inf, -inf)`` by the caller.

    Returns:
        The number of boxes written (a box equal to the previous one is not repeated).
    """
    h, w = depth.shape
    nu = (w + stride - 1) // stride
    box = np.empty((7, nu), np.float32)  # one row's boxes and validity
    m00, m01, m02, m10, m11, m12 = M[0, 0], M[0, 1], M[0, 2], M[1, 0], M[1, 1], M[1, 2]
    m20, m21, m22, t0, t1, t2 = M[2, 0], M[2, 1], M[2, 2], t[0], t[1], t[2]
    k = 0
    i = 0
    for v in range(0, h, stride):
        row = depth[v, ::stride]
        r0s, r1s, r2s = rays[0, i : i + nu], rays[1, i : i + nu], rays[2, i : i + nu]
        for j in range(nu):  # branch-free: vectorised
            d = row[j]
            r0, r1, r2 = r0s[j], r1s[j], r2s[j]
            q0 = t0 + (m00 * r0 + m01 * r1 + m02 * r2) * d
            q1 = t1 + (m10 * r0 + m11 * r1 + m12 * r2) * d
            q2 = t2 + (m20 * r0 + m21 * r1 + m22 * r2) * d
            box[0, j], box[1, j], box[2, j] = np.ceil(q0 - a), np.ceil(q1 - a), np.ceil(q2 - a)
            box[3, j], box[4, j], box[5, j] = np.floor(q0 + c), np.floor(q1 + c), np.floor(q2 + c)
            box[6, j] = np.float32((d > 0) & (d < np.inf))
        i += nu
        for j in range(nu):
            if box[6, j] > 0:
                k = _write_box(
                    box[0, j], box[1, j], box[2, j], box[3, j], box[4, j], box[5, j],
                    lo, hi, k, bounds,
                )  # fmt: skip
    return k


def _point_block_bounds_py(qb, a, c, lo, hi, bounds):
    """The boxes of blocks of points ``qb`` ``(3, P)`` float32 in block units, first block
    ``ceil(qb - a)`` and last ``floor(qb + c)`` per axis, into ``lo`` / ``hi``
    (:func:`_write_box`); returns the number of boxes written."""
    k = 0
    for i in range(qb.shape[1]):
        q0, q1, q2 = qb[0, i], qb[1, i], qb[2, i]
        k = _write_box(
            np.ceil(q0 - a), np.ceil(q1 - a), np.ceil(q2 - a),
            np.floor(q0 + c), np.floor(q1 + c), np.floor(q2 + c), lo, hi, k, bounds,
        )  # fmt: skip
    return k


def _boxes_to_blocks_py(lo, hi, n, mn, dims):
    """``(B, 3)`` int64 coordinates, in key order, of the blocks of the first ``n`` boxes
    ``lo[k] .. hi[k]`` (inclusive, ``(P, 3)`` float32), inside the box of blocks starting
    at ``mn`` ``(3,)`` int64 of size ``dims`` ``(3,)`` int64: marked in a bitmap and read
    back row-major."""
    ny, nz = dims[1], dims[2]
    occ = np.zeros(dims[0] * ny * nz, np.bool_)
    count = 0
    for k in range(n):
        x0, y0, z0 = (
            np.int64(lo[k, 0]) - mn[0],
            np.int64(lo[k, 1]) - mn[1],
            np.int64(lo[k, 2]) - mn[2],
        )
        x1, y1, z1 = (
            np.int64(hi[k, 0]) - mn[0],
            np.int64(hi[k, 1]) - mn[1],
            np.int64(hi[k, 2]) - mn[2],
        )
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                for z in range(z0, z1 + 1):
                    f = (x * ny + y) * nz + z
                    if not occ[f]:
                        occ[f] = True
                        count += 1
    out = np.empty((count, 3), np.int64)
    j = 0
    for f in range(occ.shape[0]):
        if occ[f]:
            out[j, 0] = f // (ny * nz) + mn[0]
            out[j, 1] = (f // nz) % ny + mn[1]
            out[j, 2] = f % nz + mn[2]
            j += 1
    return out


def _find_keys_py(index, slots, keys):
    """Slots ``(M,)`` int64 of ``keys`` ``(M,)`` in the sorted ``index`` (slot of each key
    ``slots``), -1 where a key is absent (binary search)."""
    out = np.empty(keys.shape[0], np.int64)
    for j in range(keys.shape[0]):
        key = keys[j]
        a, b = 0, index.shape[0]  # the first position whose key is >= key, in [a, b]
        while a < b:
            mid = (a + b) // 2
            if index[mid] < key:
                a = mid + 1
            else:
                b = mid
        out[j] = slots[a] if a < index.shape[0] and index[a] == key else -1
    return out


def _merge_keys_py(index, slots, new_keys, new_slots):
    """The sorted index ``(index, slots)`` with the absent, sorted ``new_keys`` and their
    ``new_slots`` inserted: ``(keys, slots)`` of length ``N + M``, one merge."""
    n, m = index.shape[0], new_keys.shape[0]
    keys = np.empty(n + m, np.int64)
    out = np.empty(n + m, np.int64)
    i = j = 0
    for k in range(n + m):
        if j >= m or (i < n and index[i] < new_keys[j]):
            keys[k], out[k] = index[i], slots[i]
            i += 1
        else:
            keys[k], out[k] = new_keys[j], new_slots[j]
            j += 1
    return keys, out


def _fuse_blocks_py(store, slots, coords, step, origin, A, c, local, depth, rgb, inv_t, weight):
    """Fuse one frame into the rows ``slots`` ``(M,)`` of ``store`` ``(cap, 5, n)`` (tsdf,
    weight, R, G, B), in place; row ``j``'s first voxel is at ``origin + coords[j] · step``.

    The tensor path's operations (:func:`~depthstream.reconstruction.tsdf.fuse_rows`) in
    the same order, against the depth padded by a pixel of "no depth": per row, a
    branch-free (vectorised) loop projects the voxels to their padded pixels, and a second
    loop updates the voxels observed.

    Args:
        store: float32 voxel storage.
        slots: int64 rows of the frame's blocks.
        coords: ``(M, 3)`` int64 lattice coordinates of the rows, in units of ``step``.
        step, origin: float64 spacing and ``(3,)`` world position of coordinate 0.
        A, c: ``(3, 3)`` and ``(3,)`` float64: ``A X + c = (z·u'', z·v'', z)`` with
            ``u'' = u + 1.5`` (the padded image's pixel, as the tensor path).
        local: ``(3, n)`` float32 offsets of a row's voxels in that space.
        depth: ``(H, W)`` float32 z-depth (pixels not finite and ``> 0`` observe nothing).
        rgb: ``(H, W, 3)`` uint8 colours, or ``(0, 0, 3)`` for none.
        inv_t: ``1 / trunc``; weight: the observation's weight.
    """
    n = local.shape[1]
    h, w = depth.shape
    wp = w + 2
    f32 = np.float32
    u_hi, v_hi, it, w_obs = f32(w + 1), f32(h + 1), f32(inv_t), f32(weight)
    with_color = rgb.shape[0] == h and h > 0
    lookup = _padded_depth(depth)
    pix = np.empty(n, np.int64)
    zs = np.empty(n, np.float32)
    for j in range(slots.shape[0]):
        s = slots[j]
        x = origin[0] + coords[j, 0] * step
        y = origin[1] + coords[j, 1] * step
        zc = origin[2] + coords[j, 2] * step
        h0 = f32(c[0] + (A[0, 0] * x + A[0, 1] * y + A[0, 2] * zc))
        h1 = f32(c[1] + (A[1, 0] * x + A[1, 1] * y + A[1, 2] * zc))
        h2 = f32(c[2] + (A[2, 0] * x + A[2, 1] * y + A[2, 2] * zc))
        for i in range(n):  # branch-free: vectorised
            z = h2 + local[2, i]
            u = min(max((h0 + local[0, i]) / z, f32(0.0)), u_hi)  # clamped to the padding
            v = min(max((h1 + local[1, i]) / z, f32(0.0)), v_hi)
            front = z > 0  # else the padding
            pu = np.int32(u) if front else np.int32(0)
            pv = np.int32(v) if front else np.int32(0)
            pix[i] = np.int64(pv) * wp + np.int64(pu)
            zs[i] = z
        for i in range(n):
            p = pix[i]
            sdf = (lookup[p] - zs[i]) * it
            if not sdf >= f32(-1.0):  # also where there is no depth (-inf)
                continue
            obs = min(sdf, f32(1.0))
            w_new = store[s, 1, i] + w_obs
            gain = w_obs / max(w_new, f32(1e-30))
            store[s, 1, i] = w_new
            store[s, 0, i] = _lerp(store[s, 0, i], obs, gain)
            if with_color:
                pv = p // wp
                pu = p - pv * wp
                for k in range(3):
                    col = f32(rgb[pv - 1, pu - 1, k])
                    store[s, 2 + k, i] = _lerp(store[s, 2 + k, i], col, gain)


def _padded_depth_py(depth):
    """``((H+2)·(W+2),)`` float32: ``depth`` ``(H, W)`` padded by one pixel on every side,
    ``-inf`` in the padding and where the depth is not finite and ``> 0``."""
    h, w = depth.shape
    out = np.full((h + 2) * (w + 2), -np.inf, np.float32)
    for v in range(h):
        for u in range(w):
            d = depth[v, u]
            if d > 0 and d < np.inf:
                out[(v + 1) * (w + 2) + u + 1] = d
    return out


def _lerp_py(a, b, t):
    """``a + t (b - a)`` as ``torch.lerp`` computes it (``b - (b - a)(1 - t)`` for
    ``|t| >= ½``)."""
    if abs(t) < 0.5:
        return a + t * (b - a)
    return b - (b - a) * (np.float32(1.0) - t)


if njit is not None:
    _jit = njit(cache=True, nogil=True, error_model="numpy")  # IEEE division, as torch
    _inline = njit(cache=True, inline="always")
    _lerp = _inline(_lerp_py)
    _padded_depth = _inline(_padded_depth_py)
    _write_box = _inline(_write_box)
    pixel_block_bounds = _jit(_pixel_block_bounds_py)
    point_block_bounds = _jit(_point_block_bounds_py)
    boxes_to_blocks = _jit(_boxes_to_blocks_py)
    find_keys = _jit(_find_keys_py)
    merge_keys = _jit(_merge_keys_py)
    fuse_blocks = _jit(_fuse_blocks_py)  # compiled once, cached
else:  # pragma: no cover
    _lerp, _padded_depth = _lerp_py, _padded_depth_py
    pixel_block_bounds = point_block_bounds = boxes_to_blocks = None
    find_keys = merge_keys = fuse_blocks = None
