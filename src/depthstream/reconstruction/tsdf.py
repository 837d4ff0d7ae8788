"""TSDF fusion of depth maps into a surface (the paper's 3D reconstruction step).

The paper fuses its predicted depths and poses with the TSDF of Endo-Depth-and-Motion
(Recasens et al., ref. [18]), i.e. Curless & Levoy's volumetric running average with a
*projective* signed distance, as in KinectFusion / Open3D / Zeng's ``tsdf-fusion-python``:

* every voxel centre is projected into the camera and reads the depth ``D`` of the
  nearest pixel (no interpolation, which would invent surfaces across depth edges);
* ``sdf = D - z`` (z-distance along the optical axis), kept where ``D`` is valid, the voxel
  is in front of the camera and ``sdf >= -trunc``; the observation is
  ``min(1, sdf / trunc)``;
* ``tsdf ← (W·tsdf + w·obs) / (W + w)``, ``W ← W + w`` (colour is averaged alike;
  computed as ``tsdf + (obs - tsdf)·w / (W + w)``).

The surface is the zero level set, extracted with scikit-image's marching cubes. Only
cubes whose eight corners were all observed are meshed: a voxel behind the surface
(``sdf < -trunc``) is never observed, and letting marching cubes see it (e.g. as +1) would
create a phantom surface one truncation distance behind the real one.

The rule lives in one place, :func:`fuse_rows` (the tensor path, any device), with its
compiled CPU mirror :func:`~depthstream.reconstruction.tsdf_kernels.fuse_blocks` (Numba,
the same float32 operations, tested equal); :func:`fuse_frame` runs one or the other over
*rows* of voxels, each row a run of voxels ``first + local offsets``. Two volumes use it
on the same voxel lattice: :class:`TSDFVolume` holds every voxel of a box (a row per
``(x, y)`` column) and visits all of them per frame; :class:`SparseTSDFVolume` holds voxel
blocks allocated only near the observed surfaces (voxel hashing with a sorted block index;
a row per block), visits only the blocks near each frame's points and meshes block by
block, so its memory and time grow with the surface, not with the box. No library does
this projective fusion in torch (Open3D is not a dependency), hence the hand-written update.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from depthstream.reconstruction import tsdf_kernels
from depthstream.reconstruction.mesh import (
    marching_cubes_blocks,
    marching_cubes_observed,
    weld_vertices,
)
from depthstream.reconstruction.pointcloud import colors_to_uint8, depth_to_points


@dataclass
class FrameInputs:
    """One frame checked and moved to the fusion device (see :func:`prepare_frame`).

    Attributes:
        depth: ``(H, W)`` contiguous float32 z-depth as given (pixels not finite and
            ``> 0`` are invalid).
        K: ``(3, 3)`` float64 intrinsics.
        T_world_cam: ``(4, 4)`` float64 camera-to-world pose.
        color: ``(H, W, 3)`` contiguous uint8 colours, or None.
    """

    depth: Tensor
    K: Tensor
    T_world_cam: Tensor
    color: Tensor | None

    @property
    def height(self) -> int:
        """Image height."""
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        """Image width."""
        return int(self.depth.shape[1])

    def valid(self) -> Tensor:
        """``(H, W)`` bool: the depth is finite and ``> 0`` (NaN fails both tests)."""
        return (self.depth > 0) & (self.depth < math.inf)

    def padded_projection(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, c)`` float64 NumPy, ``(3, 3)`` and ``(3,)``: ``A X + c = (z·u'', z·v'', z)``
        for a world point ``X`` at depth ``z`` projecting to pixel ``(u'' - 1.5, v'' - 1.5)``
        (the intrinsics shifted by 1.5 pixels, so ``floor(u'')`` is the nearest pixel of the
        image padded by one pixel on each side): ``A = K' Rᵀ``, ``c = -A t`` for the pose
        ``(R, t)`` (3×3 arithmetic, in NumPy on the host)."""
        K = self.K.cpu().numpy().copy()
        T = self.T_world_cam.cpu().numpy()
        K[:2] += 1.5 * K[2:3]
        A = K @ T[:3, :3].T
        return A, -(A @ T[:3, 3])


def prepare_frame(
    depth: Tensor, K: Tensor, T_world_cam: Tensor, color: Tensor | None, device, what: str
) -> FrameInputs:
    """Check a frame's depth / intrinsics / pose / colour and put them on ``device``.

    Args:
        depth: ``(H, W)`` (or ``(1, H, W)``) z-depth.
        K: ``(3, 3)`` intrinsics.
        T_world_cam: ``(4, 4)`` camera-to-world pose.
        color: optional ``(H, W, 3)`` (uint8, or float ``[0, 1]`` / ``[0, 255]``).
        device: the volume's device.
        what: the caller's name, for error messages.

    Returns:
        :class:`FrameInputs`.
    """
    depth = torch.as_tensor(depth)
    if depth.dim() == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.dim() != 2:
        raise ValueError(f"{what}: depth must be (H, W), got {tuple(depth.shape)}")
    h, w = depth.shape
    depth = depth.to(device, torch.float32).contiguous()
    K = torch.as_tensor(K, device=device).to(torch.float64).reshape(3, 3)
    T = torch.as_tensor(T_world_cam, device=device).to(torch.float64).reshape(4, 4)
    col = None
    if color is not None:
        color = torch.as_tensor(color, device=device)
        if color.shape != (h, w, 3):
            raise ValueError(f"{what}: color must be ({h}, {w}, 3), got {tuple(color.shape)}")
        col = colors_to_uint8(color).contiguous()
    return FrameInputs(depth, K, T, col)


def padded_tables(frame: FrameInputs) -> tuple[Tensor, Tensor | None]:
    """The frame padded by one pixel of "no depth" on every side, for :func:`fuse_rows`:
    ``((H+2)·(W+2),)`` float32 depth with ``-inf`` where there is none (so ``D - z`` fails
    any truncation test there and no bounds mask is needed) and ``(3, (H+2)·(W+2))``
    float32 colour planes (or None)."""
    h, w = frame.height, frame.width
    dev = frame.depth.device
    lookup = torch.full((h + 2, w + 2), -math.inf, device=dev)
    lookup[1:-1, 1:-1] = torch.where(frame.valid(), frame.depth, -math.inf)
    colors = None
    if frame.color is not None:
        colors = torch.zeros((3, h + 2, w + 2), device=dev)
        colors[:, 1:-1, 1:-1] = frame.color.permute(2, 0, 1)
        colors = colors.view(3, -1)
    return lookup.view(-1), colors


def fuse_rows(
    store: Tensor, rows: Tensor, hc: Tensor, local: Tensor, tables, inv_t: float, weight: float
) -> None:
    """The fusion rule (the module docstring's) on the voxels of rows ``rows`` ``(M,)`` of
    ``store`` ``(R, 5, n)`` (tsdf, weight, R, G, B), in place: one gather, a few in-place
    passes over ``(M, n)`` voxels and one write.

    Args:
        store: float32 voxel storage.
        rows: int64 rows to update.
        hc: ``(3, M)`` float32 ``(z·u'', z·v'', z)`` of each row's first voxel
            (:meth:`FrameInputs.padded_projection`).
        local: ``(3, n)`` float32 offsets of a row's voxels in that space.
        tables: :func:`padded_tables`' ``(lookup, colors)`` of the frame ``(H, W)`` and
            ``(W, H)``; the padded image's last column and row are ``W + 1``, ``H + 1``.
        inv_t: ``1 / trunc``; weight: the observation's weight.
    """
    (lookup, colors), (w, h) = tables
    m, n = rows.numel(), local.shape[1]
    hom = hc[:, :, None] + local[:, None, :]  # (3, M, n)
    z = hom[2]
    behind = float((hc[2] + local[2].min()).min()) <= 0  # some voxel not in front
    uv = hom[:2].div_(z)
    uv[0].clamp_(0.0, w + 1.0)  # u'', v'' clamped to the padding
    uv[1].clamp_(0.0, h + 1.0)
    if behind:
        uv.masked_fill_((z <= 0)[None], 0.0)  # reads the padding
    pix = uv.to(torch.int32)  # floor (all >= 0): the nearest padded pixel
    pix = torch.add(pix[0], pix[1], alpha=w + 2).view(-1)
    sdf = lookup.index_select(0, pix).view(m, n).sub_(z).mul_(inv_t)  # (D - z) / trunc
    w_obs = torch.ge(sdf, -1.0, out=torch.empty_like(sdf))  # 1 where observed
    if weight != 1.0:
        w_obs.mul_(weight)
    obs = sdf.clamp_(-2.0, 1.0)
    blocks = store.index_select(0, rows)  # (M, 5, n)
    w_new = blocks[:, 1].add_(w_obs)
    gain = w_obs.div_(w_new.clamp(min=1e-30))  # w / W' where observed, else 0
    blocks[:, 0].lerp_(obs, gain)  # tsdf + (obs - tsdf) · w / W'
    if colors is not None:
        c_obs = colors.index_select(1, pix).view(3, m, n).permute(1, 0, 2)
        blocks[:, 2:].lerp_(c_obs, gain[:, None])
    # written as 16-byte elements: the scatter costs per element, not per byte
    wide = torch.complex128 if n % 4 == 0 else torch.float32
    store.view(wide)[rows] = blocks.view(wide)


@dataclass
class VoxelRows:
    """Rows of voxels to fuse (see :func:`fuse_frame`): row ``j`` is row ``rows[j]`` of
    ``store`` ``(R, 5, n)`` and its voxels are at
    ``origin + coords[j] · step + offsets · voxel_size``.

    Attributes:
        store: ``(R, 5, n)`` float32 storage (tsdf, weight, R, G, B).
        rows: ``(M,)`` int64 rows of ``store``.
        coords: ``(M, 3)`` int64 lattice coordinates of the rows' first voxels, in ``step``s.
        step: world length of a unit of ``coords``.
        origin: ``(3,)`` world position of coordinate 0 (the centre of voxel ``(0, 0, 0)``).
        offsets: ``(3, n)`` float32 NumPy voxel offsets of a row's voxels.
    """

    store: Tensor
    rows: Tensor
    coords: Tensor
    step: float
    origin: Tensor
    offsets: np.ndarray


def fuse_frame(
    vox: VoxelRows, frame: FrameInputs, voxel_size: float, trunc: float, weight: float,
    chunk: int, compiled: bool,
) -> None:  # fmt: skip
    """Fuse one frame into the rows ``vox`` (Curless & Levoy's running average, the module
    docstring's rule): with the compiled loop
    (:func:`~depthstream.reconstruction.tsdf_kernels.fuse_blocks`) where ``compiled`` (a CPU
    volume with Numba), else :func:`fuse_rows` ``chunk`` rows at a time."""
    A, c = frame.padded_projection()
    local = (A * voxel_size).astype(np.float32) @ vox.offsets  # (3, n) float32
    if compiled:
        rgb = _NO_COLOR if frame.color is None else frame.color.numpy()
        tsdf_kernels.fuse_blocks(
            vox.store.numpy(), vox.rows.numpy(), vox.coords.numpy(), vox.step,
            vox.origin.double().numpy(), A, c, local, frame.depth.numpy(), rgb,
            1.0 / trunc, weight,
        )  # fmt: skip
        return
    dev = vox.store.device
    A, c, local = (torch.from_numpy(x).to(dev) for x in (A, c, local))
    origin = vox.origin.double()
    tables = (padded_tables(frame), (frame.width, frame.height))
    for start in range(0, vox.rows.numel(), chunk):
        rows = vox.rows[start : start + chunk]
        corner = origin + vox.coords[start : start + chunk].double() * vox.step
        hc = torch.addmm(c[None], corner, A.T).float().T.contiguous()  # (3, M)
        fuse_rows(vox.store, rows, hc, local, tables, 1.0 / trunc, weight)


_NO_COLOR = np.zeros((0, 0, 3), np.uint8)


def use_compiled(kernel: str, device: torch.device, what: str) -> bool:
    """Whether a volume on ``device`` fuses with the compiled CPU loops: ``kernel`` is
    ``"auto"`` (yes on CPU where Numba is installed) or ``"torch"`` (never)."""
    if kernel not in ("auto", "torch"):
        raise ValueError(f"{what}: kernel must be auto or torch, got {kernel!r}")
    return kernel == "auto" and device.type == "cpu" and tsdf_kernels.fuse_blocks is not None


class TSDFVolume:
    """A dense voxel grid holding a truncated signed distance, a weight and a colour.

    The centre of voxel ``(i, j, k)`` is at ``origin + (i, j, k) · voxel_size`` in world
    coordinates (so a marching-cubes vertex at index coordinates ``c`` is at
    ``origin + c · voxel_size``). Every frame updates every voxel of the box with
    :func:`fuse_frame`, a row per ``(i, j)`` column of voxels.

    Args:
        origin: ``(3,)`` world position of the centre of voxel ``(0, 0, 0)``.
        voxel_size: edge length of a voxel (world units).
        dims: ``(X, Y, Z)`` number of voxels along each world axis.
        trunc: truncation distance; default ``4 · voxel_size``.
        device: where the grid (and the fusion) lives.
        chunk: voxels processed at once in :meth:`integrate` by the tensor path.
        kernel: ``"auto"``: on CPU, fuse with the compiled loop of
            :mod:`~depthstream.reconstruction.tsdf_kernels` where Numba is installed (the
            same float32 operations, tested equal); ``"torch"``: always the tensor path.

    Attributes:
        tsdf, weight: ``(X, Y, Z)`` float32; color: ``(X, Y, Z, 3)`` float32 in
            ``[0, 255]`` (views of one ``(X·Y, 5, Z)`` storage).
    """

    def __init__(
        self,
        origin,
        voxel_size: float,
        dims: Sequence[int],
        trunc: float | None = None,
        device: torch.device | str | None = None,
        chunk: int = 1 << 21,
        kernel: str = "auto",
    ) -> None:
        if voxel_size <= 0:
            raise ValueError(f"TSDFVolume: voxel_size must be > 0, got {voxel_size}")
        dims = tuple(int(d) for d in dims)
        if len(dims) != 3 or min(dims) < 2:
            raise ValueError(f"TSDFVolume: dims must be three integers >= 2, got {dims}")
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.origin = torch.as_tensor(origin, dtype=torch.float32, device=self.device).reshape(3)
        self.voxel_size = float(voxel_size)
        self.dims = dims
        self.trunc = float(trunc) if trunc is not None else 4.0 * self.voxel_size
        if self.trunc <= 0:
            raise ValueError(f"TSDFVolume: trunc must be > 0, got {trunc}")
        self.chunk = int(chunk)
        self._compiled = use_compiled(kernel, self.device, "TSDFVolume")
        nx, ny, nz = dims
        dev = self.device
        self._store = torch.zeros((nx * ny, 5, nz), dtype=torch.float32, device=dev)
        self._store[:, 0] = 1.0
        self.tsdf = self._store[:, 0].view(dims)
        self.weight = self._store[:, 1].view(dims)
        self.color = self._store[:, 2:].permute(0, 2, 1).view(*dims, 3)
        ij = torch.stack(torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij"), -1)
        coords = torch.cat([ij.reshape(-1, 2), torch.zeros((nx * ny, 1), dtype=torch.int64)], 1)
        offsets = np.zeros((3, nz), np.float32)
        offsets[2] = np.arange(nz)
        rows = torch.arange(nx * ny)
        self._rows = VoxelRows(
            self._store, rows.to(dev), coords.to(dev), self.voxel_size, self.origin, offsets
        )

    @classmethod
    def from_bounds(
        cls,
        lower,
        upper,
        voxel_size: float,
        trunc: float | None = None,
        device: torch.device | str | None = None,
        **kwargs,
    ) -> TSDFVolume:
        """A volume covering the world box ``[lower, upper]`` (``(3,)`` each) with voxels of
        ``voxel_size``; see :func:`bounds_from_frames` to get the box from depth maps."""
        lo = torch.as_tensor(lower, dtype=torch.float64).reshape(3)
        hi = torch.as_tensor(upper, dtype=torch.float64).reshape(3)
        if bool((hi <= lo).any()):
            raise ValueError(
                f"TSDFVolume.from_bounds: upper {hi.tolist()} must exceed lower {lo.tolist()}"
            )
        dims = [max(2, math.ceil(float(e) / voxel_size) + 1) for e in (hi - lo)]
        return cls(lo.float(), voxel_size, dims, trunc=trunc, device=device, **kwargs)

    @property
    def num_voxels(self) -> int:
        """Number of voxels in the box."""
        return math.prod(self.dims)

    def voxel_centers(self, flat_index: Tensor) -> Tensor:
        """World coordinates ``(N, 3)`` of the voxels with the given row-major flat indices ``(N,)``."""
        _, ny, nz = self.dims
        i = torch.div(flat_index, ny * nz, rounding_mode="floor")
        j = torch.div(flat_index, nz, rounding_mode="floor") % ny
        k = flat_index % nz
        ijk = torch.stack([i, j, k], dim=1).to(torch.float32)
        return self.origin + ijk * self.voxel_size

    @torch.no_grad()
    def integrate(
        self,
        depth: Tensor,
        K: Tensor,
        T_world_cam: Tensor,
        color: Tensor | None = None,
        weight: float = 1.0,
    ) -> None:
        """Fuse one depth map into every voxel of the box (Curless & Levoy running weighted
        average, see the module docstring).

        Args:
            depth: ``(H, W)`` z-depth; pixels ``<= 0`` or non-finite are ignored.
            K: ``(3, 3)`` intrinsics of the depth map.
            T_world_cam: ``(4, 4)`` camera-to-world pose.
            color: optional ``(H, W, 3)`` image (uint8, or float ``[0, 1]`` / ``[0, 255]``).
            weight: weight of this observation.
        """
        frame = prepare_frame(depth, K, T_world_cam, color, self.device, "TSDFVolume.integrate")
        chunk = max(1, self.chunk // self.dims[2])  # rows of Z voxels
        fuse_frame(self._rows, frame, self.voxel_size, self.trunc, weight, chunk, self._compiled)

    def extract_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fused surface: marching cubes at level 0 over the fully observed cubes
        (:func:`~depthstream.reconstruction.mesh.marching_cubes_observed`).

        Returns:
            ``(verts, faces, colors)``: ``(V, 3)`` float32 world positions, ``(F, 3)`` int64
            vertex indices and ``(V, 3)`` uint8 colours (of the nearest voxel).

        Raises:
            ValueError: nothing was integrated, or the volume holds no zero crossing.
        """
        observed = (self.weight > 0).cpu().numpy()
        verts, faces = marching_cubes_observed(
            self.tsdf.cpu().numpy(), observed, "TSDFVolume.extract_mesh"
        )
        idx = np.clip(np.rint(verts).astype(np.int64), 0, np.array(self.dims) - 1)
        colors = (
            colors_to_uint8(self.color[tuple(torch.as_tensor(idx.T, device=self.device))])
            .cpu()
            .numpy()
        )
        world = self.origin.cpu().numpy() + verts.astype(np.float32) * self.voxel_size
        return world.astype(np.float32), faces.astype(np.int64), colors


def _box_dims(mn: list, mx: list) -> list[int]:
    """Size of the box of blocks ``[mn, mx]`` (inclusive, per axis), checking that it fits
    the block keys."""
    if min(mn) < -_KEY_HALF or max(mx) >= _KEY_HALF:
        raise ValueError(
            "SparseTSDFVolume: a point lies more than 2^20 blocks from the origin; "
            "use a larger voxel_size or an origin nearer the scene."
        )
    return [int(x1 - x0) + 1 for x0, x1 in zip(mn, mx, strict=True)]


#: Block coordinates are packed into one int64 key with this many bits per axis (signed).
_KEY_BITS = 21
_KEY_HALF = 1 << (_KEY_BITS - 1)


def block_keys(coords: Tensor) -> Tensor:
    """Pack ``(..., 3)`` int64 block coordinates (each in ``[-2²⁰, 2²⁰)``) into ``(...)``
    int64 keys whose order is the lexicographic order of ``(x, y, z)``."""
    c = coords + _KEY_HALF
    return (c[..., 0] << (2 * _KEY_BITS)) | (c[..., 1] << _KEY_BITS) | c[..., 2]


def key_coords(keys: Tensor) -> Tensor:
    """Inverse of :func:`block_keys`: ``(...)`` int64 keys → ``(..., 3)`` block coordinates."""
    mask = (1 << _KEY_BITS) - 1
    return (
        torch.stack([keys >> (2 * _KEY_BITS), (keys >> _KEY_BITS) & mask, keys & mask], dim=-1)
        - _KEY_HALF
    )


class SparseTSDFVolume:
    """A TSDF held in voxel blocks allocated only near observed surfaces (voxel hashing).

    The voxel lattice is that of :class:`TSDFVolume` with the same ``origin``: voxel
    ``(i, j, k)`` (any integers) has its centre at ``origin + (i, j, k) · voxel_size``.
    Voxels live in blocks of ``block_size³``; block ``b`` holds voxels
    ``b · block_size + [0, block_size)³``. As in voxel hashing (Nießner et al., "Real-time
    3D Reconstruction at Scale using Voxel Hashing", 2013) and Open3D's
    ``ScalableTSDFVolume``, each frame

    1. back-projects its valid pixels (every ``alloc_stride``-th; 1 = all) and allocates
       every block holding a voxel within ``trunc`` of one of those points (per axis, so
       the ``± trunc`` box around each point), found in a sorted key index;
    2. fuses the frame into all voxels of exactly those blocks with :func:`fuse_frame`,
       the rule of :class:`TSDFVolume` (a row per block).

    On CPU with Numba both steps run as compiled loops over the pixels and the blocks'
    voxels (:mod:`~depthstream.reconstruction.tsdf_kernels`); elsewhere as tensor ops.

    Memory is ``20 bytes`` per allocated voxel (tsdf, weight, RGB as float32) and grows
    with the observed surface, not with the scene's bounding box. Unlike the dense box, a
    frame does not update allocated blocks it sees only as free space far in front of its
    surface (as Open3D's scalable volume); with consistent depth this changes the mesh
    only where a surface is seen at grazing angles.

    Args:
        voxel_size: edge length of a voxel (world units).
        trunc: truncation distance; default ``4 · voxel_size``.
        origin: ``(3,)`` world position of the centre of voxel ``(0, 0, 0)``.
        block_size: voxels along a block's edge.
        device: where the blocks (and the fusion) live.
        alloc_stride: pixel subsampling of the allocation's back-projection.
        chunk: blocks fused at once by the tensor path (bounds the working memory).
        kernel: ``"auto"``: on CPU, fuse with the compiled loop of
            :mod:`~depthstream.reconstruction.tsdf_kernels` where Numba is installed (the
            same float32 operations, tested equal); ``"torch"``: always the tensor path.

    Attributes:
        block_coords: ``(N, 3)`` int64 coordinates of the allocated blocks, by slot.
        tsdf, weight: ``(capacity, block_size³)`` float32, row ``slot`` = that block's
            voxels in row-major ``(i, j, k)`` order (rows past ``N`` are spare capacity).
        color: ``(3, capacity, block_size³)`` float32 RGB planes in ``[0, 255]``.
        (All three are views of one ``(capacity, 5, block_size³)`` tensor.)

    The allocation decides on the frame's back-projected points in float32 lattice units
    (a point within ~1e-5 voxel of a box face may fall on either side).
    """

    def __init__(
        self,
        voxel_size: float,
        trunc: float | None = None,
        origin=(0.0, 0.0, 0.0),
        block_size: int = 8,
        device: torch.device | str | None = None,
        alloc_stride: int = 1,
        chunk: int = 128,
        kernel: str = "auto",
    ) -> None:
        if not voxel_size > 0:
            raise ValueError(f"SparseTSDFVolume: voxel_size must be > 0, got {voxel_size}")
        if int(block_size) != block_size or block_size < 2:
            raise ValueError(
                f"SparseTSDFVolume: block_size must be an integer >= 2, got {block_size}"
            )
        if int(alloc_stride) != alloc_stride or alloc_stride < 1:
            raise ValueError(f"SparseTSDFVolume: alloc_stride must be >= 1, got {alloc_stride}")
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.voxel_size = float(voxel_size)
        self.trunc = float(trunc) if trunc is not None else 4.0 * self.voxel_size
        if not self.trunc > 0:
            raise ValueError(f"SparseTSDFVolume: trunc must be > 0, got {trunc}")
        self.origin = torch.as_tensor(origin, dtype=torch.float64, device=self.device).reshape(3)
        self.block_size = int(block_size)
        self.alloc_stride = int(alloc_stride)
        self.chunk = int(chunk)
        # the compiled CPU loops (tsdf_kernels) where Numba is installed, else the tensor path
        compiled = use_compiled(kernel, self.device, "SparseTSDFVolume")
        self._kernel = tsdf_kernels.fuse_blocks if compiled else None
        self._scratch = np.zeros((0, 3), np.float32)  # the compiled block search's boxes
        n = self.block_size**3
        dev = self.device
        self.block_coords = torch.zeros((0, 3), dtype=torch.int64, device=dev)
        self._keys = torch.zeros(0, dtype=torch.int64, device=dev)  # sorted
        self._slots = torch.zeros(0, dtype=torch.int64, device=dev)  # block of each key
        self._set_store(torch.zeros((0, 5, n), dtype=torch.float32, device=dev))
        self._rays_key: tuple | None = None  # the pixel rays' intrinsics and image size
        r = torch.arange(self.block_size, device=dev)
        self._local = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1).reshape(n, 3)
        self._offsets = self._local.T.float().cpu().numpy()  # (3, n) for fuse_frame

    @property
    def num_blocks(self) -> int:
        """Number of allocated blocks."""
        return int(self.block_coords.shape[0])

    @property
    def num_voxels(self) -> int:
        """Number of allocated voxels (``num_blocks · block_size³``)."""
        return self.num_blocks * self.block_size**3

    @property
    def nbytes(self) -> int:
        """Bytes held by the blocks (tsdf, weight, colour, with the spare capacity of the
        last doubling, and the block index)."""
        tensors = (self._store, self.block_coords, self._keys, self._slots)
        return sum(t.numel() * t.element_size() for t in tensors)

    def blocks_near(self, points: Tensor) -> Tensor:
        """Block coordinates ``(M, 3)`` (unique, in key order) of the blocks holding a voxel
        within ``trunc`` of some point, per axis: voxel ``i`` with
        ``|origin + i · voxel_size - p| <= trunc`` on every axis.

        Args:
            points: ``(P, 3)`` world points (decided in float64).
        """
        q = (points.to(self.device, torch.float64) - self.origin) / self.voxel_size
        return self._blocks_near_grid(q.T.contiguous())

    def _blocks_near_grid(self, q: Tensor) -> Tensor:
        """:meth:`blocks_near` of points ``q`` ``(3, P)`` given in lattice units,
        ``(p - origin) / voxel_size`` (float32 or float64)."""
        r = self.trunc / self.voxel_size
        b = float(self.block_size)
        # blocks of the first and last voxel of each point's box: floor(ceil(q - r) / b)
        # and floor(floor(q + r) / b) = floor((q + r) / b); exact for integers in float
        lo = torch.ceil(q - r)
        if r < 0.5:  # a box may then hold no voxel at all
            nonempty = (lo <= torch.floor(q + r)).all(0)
            q, lo = q[:, nonempty], lo[:, nonempty]
        if q.shape[1] == 0:
            return torch.zeros((0, 3), dtype=torch.int64, device=self.device)
        b_lo = lo.div_(b).floor_()
        b_hi = q.add(r).div_(b).floor_()
        # neighbouring pixels mostly share their block box: drop consecutive repeats first
        keep = torch.ones(q.shape[1], dtype=torch.bool, device=self.device)
        keep[1:] = (b_lo[:, 1:] != b_lo[:, :-1]).any(0) | (b_hi[:, 1:] != b_hi[:, :-1]).any(0)
        b_lo = b_lo[:, keep].T.to(torch.int64)
        span = b_hi[:, keep].T.to(torch.int64) - b_lo
        if bool((b_lo < -_KEY_HALF).any()) or bool((b_lo + span >= _KEY_HALF).any()):
            raise ValueError(
                "SparseTSDFVolume: a point lies more than 2^20 blocks from the origin; "
                "use a larger voxel_size or an origin nearer the scene."
            )
        s = int(span.max()) + 1
        steps = torch.arange(s, device=self.device)
        offsets = torch.stack(torch.meshgrid(steps, steps, steps, indexing="ij"), -1).reshape(-1, 3)
        cand = b_lo[:, None] + torch.minimum(offsets[None], span[:, None])  # (P', s³, 3)
        return key_coords(torch.unique(block_keys(cand.reshape(-1, 3))))

    def allocate(self, coords: Tensor) -> Tensor:
        """Slots (rows of :attr:`tsdf`, :attr:`weight`, columns of :attr:`color`) of the
        blocks ``coords`` ``(M, 3)`` (unique), allocating the missing ones (tsdf 1, weight
        0, colour 0); the slots come in the order of ``coords``."""
        if self._kernel is not None:
            return self._allocate_compiled(coords)
        slots = self._find(coords)
        missing = slots < 0
        n_new = int(missing.sum())
        if n_new:
            new_slots = torch.arange(self.num_blocks, self.num_blocks + n_new, device=self.device)
            slots[missing] = new_slots
            self._grow(n_new)
            self.block_coords = torch.cat([self.block_coords, coords[missing]])
            self._keys, order = torch.sort(torch.cat([self._keys, block_keys(coords[missing])]))
            self._slots = torch.cat([self._slots, new_slots])[order]
        return slots

    def _allocate_compiled(self, coords: Tensor) -> Tensor:
        """:meth:`allocate` with the compiled binary search and merge of
        :mod:`~depthstream.reconstruction.tsdf_kernels` (the same index, tested equal)."""
        keys = block_keys(coords.numpy())
        slots = tsdf_kernels.find_keys(self._keys.numpy(), self._slots.numpy(), keys)
        missing = slots < 0
        n_new = int(missing.sum())
        if n_new:
            new_slots = np.arange(self.num_blocks, self.num_blocks + n_new)
            slots[missing] = new_slots
            self._grow(n_new)
            self.block_coords = torch.cat([self.block_coords, coords[torch.from_numpy(missing)]])
            new_keys = keys[missing]
            order = np.argsort(new_keys)
            index, rows = tsdf_kernels.merge_keys(
                self._keys.numpy(), self._slots.numpy(), new_keys[order], new_slots[order]
            )
            self._keys, self._slots = torch.from_numpy(index), torch.from_numpy(rows)
        return torch.from_numpy(slots)

    def _grow(self, n_new: int) -> None:
        """Append ``n_new`` empty blocks to the storage (capacity doubles, amortised O(1))."""
        need = self.num_blocks + n_new
        cap = self._store.shape[0]
        if need > cap:
            cap = max(need, 2 * cap, 64)
            k = self.num_blocks
            store = torch.empty((cap, *self._store.shape[1:]), device=self.device)
            store[:k] = self._store[:k]
            store[k:] = 0.0
            store[k:, 0] = 1.0
            self._set_store(store)

    def _set_store(self, store: Tensor) -> None:
        """Hold the blocks' voxels in one ``(capacity, 5, block_size³)`` tensor (tsdf, weight,
        R, G, B of each block, so a frame gathers and writes each block once) and expose
        :attr:`tsdf`, :attr:`weight` and :attr:`color` as views of it."""
        self._store = store
        self.tsdf, self.weight = store[:, 0], store[:, 1]
        self.color = store[:, 2:].permute(1, 0, 2)

    def lookup(self, ijk: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Values of the voxels ``ijk`` ``(N, 3)`` (integer lattice indices): ``(tsdf, weight,
        color)`` ``(N,)``, ``(N,)``, ``(N, 3)``; unallocated voxels read ``(1, 0, 0)``."""
        ijk = torch.as_tensor(ijk, device=self.device).to(torch.int64)
        b = torch.div(ijk, self.block_size, rounding_mode="floor")
        local = ijk - b * self.block_size
        flat = (local[:, 0] * self.block_size + local[:, 1]) * self.block_size + local[:, 2]
        slot = self._find(b)
        have = slot >= 0
        s = slot.clamp(min=0)
        tsdf = torch.where(have, self.tsdf[s, flat] if self.num_blocks else 1.0, 1.0)
        weight = torch.where(have, self.weight[s, flat] if self.num_blocks else 0.0, 0.0)
        color = torch.where(
            have[:, None], self.color[:, s, flat].T if self.num_blocks else 0.0, 0.0
        )
        return tsdf, weight, color

    def _find(self, coords: Tensor) -> Tensor:
        """Slots ``(M,)`` of the blocks ``coords`` ``(M, 3)``, -1 where not allocated."""
        n = self._keys.numel()
        if n == 0:
            return torch.full(coords.shape[:1], -1, dtype=torch.int64, device=self.device)
        keys = block_keys(coords)
        pos = torch.searchsorted(self._keys, keys).clamp(max=n - 1)
        return torch.where(self._keys[pos] == keys, self._slots[pos], -1)

    @torch.no_grad()
    def integrate(
        self,
        depth: Tensor,
        K: Tensor,
        T_world_cam: Tensor,
        color: Tensor | None = None,
        weight: float = 1.0,
    ) -> None:
        """Fuse one depth map: allocate the blocks near its back-projected points and
        update their voxels (Curless & Levoy running weighted average). Arguments as
        :meth:`TSDFVolume.integrate`'s.
        """
        frame = prepare_frame(
            depth, K, T_world_cam, color, self.device, "SparseTSDFVolume.integrate"
        )
        r, b = self.trunc / self.voxel_size, self.block_size
        if not 0.5 <= r <= b / 2:  # else a point's box spans one or two blocks per axis
            coords = self._blocks_near_grid(self._lattice_points(frame, self.voxel_size))
        elif self._kernel is not None:  # one compiled pass over the pixels
            coords = self._frame_blocks_compiled(frame)
        else:
            coords = self._blocks_near_bitmap(self._lattice_points(frame, self.voxel_size * b))
        if coords.shape[0] == 0:
            return
        slots = self.allocate(coords)  # (may grow the storage)
        vox = VoxelRows(self._store, slots, coords, self.voxel_size * b, self.origin, self._offsets)
        fuse_frame(
            vox, frame, self.voxel_size, self.trunc, weight, self.chunk, self._kernel is not None
        )

    def _lattice_points(self, frame: FrameInputs, unit: float) -> Tensor:
        """``(3, P)`` float32 back-projections of the frame's valid pixels (every
        ``alloc_stride``-th) in lattice units of ``unit``, ``(p - origin') / unit``, where
        ``origin'`` is the centre of voxel ``(0, 0, 0)``: the points of
        :func:`~depthstream.reconstruction.pointcloud.depth_to_points`, laid out by axis,
        computed as ``d · (R' K⁻¹ (u, v, 1)) + t'`` with the pixel grid cached."""
        h, w, s = frame.height, frame.width, self.alloc_stride
        d = frame.depth[::s, ::s].reshape(-1)
        rays = self._pixel_rays(frame.K, h, w)  # (3, P) K⁻¹ (u, v, 1) of the strided pixels
        valid = frame.valid()[::s, ::s].reshape(-1)
        if not bool(valid.all()):
            idx = torch.nonzero(valid).squeeze(1)
            d, rays = d.index_select(0, idx), rays.index_select(1, idx)
        T = frame.T_world_cam / unit
        t = T[:3, 3] - self.origin / unit
        return torch.addcmul(t.float()[:, None], T[:3, :3].float() @ rays, d[None])

    def _pixel_rays(self, K: Tensor, h: int, w: int) -> Tensor:
        """``(3, P)`` float32 ``K⁻¹ (u, v, 1)`` of every ``alloc_stride``-th pixel, cached
        for the last intrinsics and image size."""
        key = (h, w, tuple(K.reshape(-1).tolist()))
        if self._rays_key != key:
            s = self.alloc_stride
            v, u = torch.meshgrid(
                torch.arange(0, h, s, device=self.device, dtype=torch.float64),
                torch.arange(0, w, s, device=self.device, dtype=torch.float64),
                indexing="ij",
            )
            pix = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)])
            self._rays = (torch.linalg.inv(K) @ pix).float()
            self._rays_key = key
        return self._rays

    def _blocks_near_bitmap(self, qb: Tensor) -> Tensor:
        """:meth:`blocks_near` of points ``qb`` ``(3, P)`` in block units,
        ``(p - origin) / (voxel_size · block_size)``, for ``½ <= r <= block_size / 2``
        (``r = trunc / voxel_size``), when a point's box spans one or two blocks per axis.

        Point ``p``'s first and last block along an axis are
        ``floor(ceil(q - r) / b) = ceil(qb - (r + b - 1) / b)`` and
        ``floor(floor(q + r) / b) = floor(qb + r / b)`` (``q = b · qb``). Each point marks its
        first block and its span pattern (one bit per axis) in a bitmap over the frame's
        box of blocks, the patterns are dilated axis by axis and the marked blocks are
        read back in key order: a handful of passes over the points, no sort.
        """
        r, b = self.trunc / self.voxel_size, float(self.block_size)
        if qb.shape[1] == 0:
            return torch.zeros((0, 3), dtype=torch.int64, device=self.device)
        if self._kernel is not None:  # the compiled marking (same float32 tests)
            qb = qb.float().contiguous().numpy()
            return self._boxes_compiled(tsdf_kernels.point_block_bounds, qb.shape[1], qb)
        mn, dims, marks = self._bitmap_marks(qb, (r + b - 1) / b, r / b)
        g = marks.view(2, 2, 2, *dims)
        for axis in range(3):  # dilate along x, then y, then z: (2,)^k + box → (2,)^(k-1) + box
            spans = g[1]
            g = g[0] | spans
            sl = [slice(None)] * g.dim()
            src = [slice(None)] * g.dim()
            off = g.dim() - 3 + axis
            sl[off], src[off] = slice(1, None), slice(None, -1)
            g[tuple(sl)] |= spans[tuple(src)]
        flat = torch.nonzero(g.reshape(-1)).squeeze(1)
        k = torch.stack(
            [flat // (dims[1] * dims[2]), (flat // dims[2]) % dims[1], flat % dims[2]], 1
        )
        return k + torch.tensor([int(x) for x in mn], device=self.device)

    def _bitmap_marks(self, qb: Tensor, a: float, c: float) -> tuple[list, list, Tensor]:
        """:meth:`_blocks_near_bitmap`'s marks by tensor ops: ``(mn, dims, marks)``, the
        box's first block and size and the ``(8 · prod(dims),)`` bool bitmap."""
        lo = torch.sub(qb, a).ceil_()
        hi = torch.add(qb, c).floor_()
        bounds = torch.cat([lo.amin(1), hi.amax(1)]).tolist()  # one sync
        mn, mx = bounds[:3], bounds[3:]
        dims = _box_dims(mn, mx)
        n_box = dims[0] * dims[1] * dims[2]
        # bitmap index: pattern (sx, sy, sz) · n_box + row-major offset of the first block,
        # = (w_lo - w_span)·lo + w_span·hi - w_lo·mn, integers exact in float32 below 2^24
        w_lo = [dims[1] * dims[2], dims[2], 1]
        w_span = [4 * n_box, 2 * n_box, n_box]
        big = max(max(map(abs, mn)), max(map(abs, mx))) + 1
        dt = torch.float32 if big * (sum(w_lo) + sum(w_span)) < 2**24 else torch.float64
        w = torch.tensor([x - y for x, y in zip(w_lo, w_span, strict=True)] + w_span, dtype=dt)
        w = w.to(self.device)
        lo, hi = lo.to(dt), hi.to(dt)
        idx = torch.mv(lo.T, w[:3]).add_(torch.mv(hi.T, w[3:]))
        idx = idx.add_(-sum(x * m for x, m in zip(w_lo, mn, strict=True)))
        marks = torch.zeros(8 * n_box, dtype=torch.bool, device=self.device)
        marks.index_fill_(0, idx.to(torch.int64), True)
        return mn, dims, marks

    def _frame_blocks_compiled(self, frame: FrameInputs) -> Tensor:
        """:meth:`_blocks_near_bitmap` of the frame's back-projected points
        (:meth:`_lattice_points` in block units) in one compiled pass over the pixels."""
        unit = self.voxel_size * self.block_size
        T = frame.T_world_cam.numpy() / unit
        M = T[:3, :3].astype(np.float32)
        t = (T[:3, 3] - self.origin.numpy() / unit).astype(np.float32)
        rays = self._pixel_rays(frame.K, frame.height, frame.width).numpy()
        args = (frame.depth.numpy(), self.alloc_stride, rays, M, t)
        return self._boxes_compiled(tsdf_kernels.pixel_block_bounds, rays.shape[1], *args)

    def _boxes_compiled(self, bounds_fn, n_max: int, *args) -> Tensor:
        """The blocks of the points' boxes found by ``bounds_fn``
        (:func:`~depthstream.reconstruction.tsdf_kernels.pixel_block_bounds` or
        ``point_block_bounds`` on ``args``, at most ``n_max`` points), read back by
        :func:`~depthstream.reconstruction.tsdf_kernels.boxes_to_blocks`: ``(B, 3)`` int64
        in key order."""
        r, b = self.trunc / self.voxel_size, float(self.block_size)
        a, c = np.float32((r + b - 1) / b), np.float32(r / b)  # the tensor path's offsets
        if self._scratch.shape[0] < 2 * n_max:
            self._scratch = np.empty((2 * n_max, 3), np.float32)
        lo, hi = self._scratch[:n_max], self._scratch[n_max : 2 * n_max]
        bounds = np.array([np.inf] * 3 + [-np.inf] * 3)
        n = bounds_fn(*args, a, c, lo, hi, bounds)
        if n == 0:
            return torch.zeros((0, 3), dtype=torch.int64, device=self.device)
        mn, mx = bounds[:3].tolist(), bounds[3:].tolist()
        dims = np.array(_box_dims(mn, mx), np.int64)
        return torch.from_numpy(
            tsdf_kernels.boxes_to_blocks(lo, hi, n, np.array(mn, np.int64), dims)
        )

    def extract_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fused surface, meshed block by block with a 1-voxel overlap.

        Every block is gathered with the first voxel layer of its seven upper neighbours
        (``(block_size + 1)³`` samples; a missing neighbour reads as unobserved), the
        blocks are stacked and meshed in one call of
        :func:`~depthstream.reconstruction.mesh.marching_cubes_observed` (no cube spans two
        blocks), and the vertices the blocks share on their seams are welded. The cubes
        meshed are exactly the dense grid's fully observed cubes, so the mesh is the dense
        volume's for the same voxel values.

        Returns:
            ``(verts, faces, colors)``: ``(V, 3)`` float32 world positions, ``(F, 3)`` int64
            vertex indices and ``(V, 3)`` uint8 colours (of the nearest voxel).

        Raises:
            ValueError: nothing was integrated, or the volume holds no zero crossing.
        """
        if self.num_blocks == 0:
            raise ValueError(
                "SparseTSDFVolume.extract_mesh: no surface in the volume (nothing integrated)"
            )
        tsdf, weight, color = self._blocks_with_overlap()
        block, local, faces = marching_cubes_blocks(
            tsdf.cpu().numpy(), (weight > 0).cpu().numpy(), "SparseTSDFVolume.extract_mesh"
        )
        base = self.block_coords.cpu().numpy()[block] * self.block_size
        grid, faces, kept = weld_vertices(base + local, faces)  # lattice coordinates
        block, base = block[kept], base[kept]
        near = np.clip(np.rint(grid).astype(np.int64) - base, 0, self.block_size)
        idx = torch.as_tensor(np.concatenate([block[:, None], near], 1).T, device=self.device)
        colors = colors_to_uint8(color[(slice(None), *idx)].T).cpu().numpy()
        world = self.origin.cpu().numpy() + grid * self.voxel_size
        return world.astype(np.float32), faces, colors

    def _blocks_with_overlap(self) -> tuple[Tensor, Tensor, Tensor]:
        """``(N, m, m, m)`` tsdf and weight and ``(N, m, m, m, 3)`` colour of every block with
        the first voxel layer of its upper neighbours, ``m = block_size + 1``."""
        b, n = self.block_size, self.num_blocks
        m = b + 1
        dev = self.device
        tsdf = torch.ones((n, m, m, m), dtype=torch.float32, device=dev)
        weight = torch.zeros((n, m, m, m), dtype=torch.float32, device=dev)
        color = torch.zeros((3, n, m, m, m), dtype=torch.float32, device=dev)
        shape = (-1, b, b, b)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    off = torch.tensor([dx, dy, dz], device=dev)
                    slot = self._find(self.block_coords + off) if (dx or dy or dz) else None
                    src = torch.arange(n, device=dev) if slot is None else slot
                    have = src >= 0
                    if not bool(have.any()):
                        continue
                    rows, src = torch.nonzero(have).squeeze(1), src[have]
                    # target region in the overlapped block, source region in the neighbour
                    tx, ty, tz = (slice(b, m) if d else slice(0, b) for d in (dx, dy, dz))
                    sx, sy, sz = (slice(0, 1) if d else slice(0, b) for d in (dx, dy, dz))
                    t = self.tsdf[src].reshape(shape)[:, sx, sy, sz]
                    w = self.weight[src].reshape(shape)[:, sx, sy, sz]
                    c = self.color[:, src].reshape(3, *shape)[:, :, sx, sy, sz]
                    tsdf[rows, tx, ty, tz] = t
                    weight[rows, tx, ty, tz] = w
                    color[:, rows, tx, ty, tz] = c
        return tsdf, weight, color


def bounds_from_frames(
    depths: Sequence[Tensor] | Tensor,
    Ks: Sequence[Tensor] | Tensor,
    poses: Sequence[Tensor] | Tensor,
    margin: float = 0.0,
    stride: int = 4,
) -> tuple[Tensor, Tensor]:
    """World box enclosing the observed surfaces of a set of frames.

    The valid depths of every frame are back-projected (every ``stride``-th pixel, via
    :func:`~depthstream.reconstruction.pointcloud.depth_to_points`) and the box of those
    points is grown by ``margin`` on every side (use at least the truncation distance so
    the band in front of and behind the surface fits).

    Args:
        depths: ``(F, H, W)`` depth maps (or a list of ``(H, W)``).
        Ks: ``(F, 3, 3)`` intrinsics, or one ``(3, 3)`` for all frames.
        poses: ``(F, 4, 4)`` camera-to-world poses.
        margin: world distance added on every side.
        stride: pixel subsampling of the back-projection.

    Returns:
        ``(lower, upper)``: ``(3,)`` float32 corners, for :meth:`TSDFVolume.from_bounds`.
    """
    depths = list(depths)
    poses = list(poses)
    if isinstance(Ks, (Tensor, np.ndarray)) and Ks.ndim == 2:
        Ks = [Ks] * len(depths)
    Ks = list(Ks)
    if not (len(depths) == len(Ks) == len(poses)) or not depths:
        raise ValueError(
            f"bounds_from_frames: {len(depths)} depths, {len(Ks)} intrinsics, {len(poses)} poses"
        )
    pts = [
        depth_to_points(torch.as_tensor(d).float(), K, T, stride=stride)[0]
        for d, K, T in zip(depths, Ks, poses, strict=True)
    ]
    allp = torch.cat([p.cpu() for p in pts]).float()
    if allp.numel() == 0:
        raise ValueError("bounds_from_frames: no valid depth in any frame")
    return allp.min(0).values - margin, allp.max(0).values + margin
