"""TSDF fusion of depth maps into a surface (the paper's 3D reconstruction step).

The paper fuses its predicted depths and poses with the TSDF of Endo-Depth-and-Motion
(Recasens et al., ref. [18]), i.e. Curless & Levoy's volumetric running average with a
*projective* signed distance, as in KinectFusion / Open3D / Zeng's ``tsdf-fusion-python``:

* every voxel centre is projected into the camera and reads the depth ``D`` of the
  nearest pixel (no interpolation, which would invent surfaces across depth edges);
* ``sdf = D - z`` (z-distance along the optical axis), kept where ``D`` is valid, the voxel
  is in front of the camera and ``sdf >= -trunc``; the observation is
  ``min(1, sdf / trunc)``;
* ``tsdf ← (W·tsdf + w·obs) / (W + w)``, ``W ← W + w`` (colour is averaged alike).

The surface is the zero level set, extracted with scikit-image's marching cubes. Only
cubes whose eight corners were all observed are meshed: a voxel behind the surface
(``sdf < -trunc``) is never observed, and letting marching cubes see it (e.g. as +1) would
create a phantom surface one truncation distance behind the real one.

The fusion is vectorised in PyTorch and runs on whatever device the volume lives on
(CUDA included); voxels are processed in chunks to bound memory. No library does this
projective fusion in torch (Open3D is not a dependency), hence the hand-written update.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from depthstream.geometry.camera import project, transform_points
from depthstream.geometry.pose import invert_transform
from depthstream.reconstruction.pointcloud import colors_to_uint8, depth_to_points


class TSDFVolume:
    """A dense voxel grid holding a truncated signed distance, a weight and a colour.

    The centre of voxel ``(i, j, k)`` is at ``origin + (i, j, k) · voxel_size`` in world
    coordinates (so a marching-cubes vertex at index coordinates ``c`` is at
    ``origin + c · voxel_size``).

    Args:
        origin: ``(3,)`` world position of the centre of voxel ``(0, 0, 0)``.
        voxel_size: edge length of a voxel (world units).
        dims: ``(X, Y, Z)`` number of voxels along each world axis.
        trunc: truncation distance; default ``4 · voxel_size``.
        device: where the grid (and the fusion) lives.
        chunk: voxels processed at once in :meth:`integrate`.
    """

    def __init__(
        self,
        origin,
        voxel_size: float,
        dims: Sequence[int],
        trunc: float | None = None,
        device: torch.device | str | None = None,
        chunk: int = 1 << 21,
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
        self.tsdf = torch.ones(dims, dtype=torch.float32, device=self.device)
        self.weight = torch.zeros(dims, dtype=torch.float32, device=self.device)
        self.color = torch.zeros((*dims, 3), dtype=torch.float32, device=self.device)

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
        """Fuse one depth map (Curless & Levoy running weighted average).

        Args:
            depth: ``(H, W)`` z-depth; pixels ``<= 0`` or non-finite are ignored.
            K: ``(3, 3)`` intrinsics of the depth map.
            T_world_cam: ``(4, 4)`` camera-to-world pose.
            color: optional ``(H, W, 3)`` image (uint8, or float ``[0, 1]`` / ``[0, 255]``).
            weight: weight of this observation.
        """
        depth = torch.as_tensor(depth)
        if depth.dim() == 3 and depth.shape[0] == 1:
            depth = depth[0]
        if depth.dim() != 2:
            raise ValueError(
                f"TSDFVolume.integrate: depth must be (H, W), got {tuple(depth.shape)}"
            )
        h, w = depth.shape
        dev = self.device
        depth = depth.to(dev, torch.float32)
        K = torch.as_tensor(K, dtype=torch.float32, device=dev).reshape(1, 3, 3)
        T_cam_world = invert_transform(
            torch.as_tensor(T_world_cam, dtype=torch.float32, device=dev).reshape(1, 4, 4)
        )
        col = None
        if color is not None:
            color = torch.as_tensor(color, device=dev)
            if color.shape != (h, w, 3):
                raise ValueError(
                    f"TSDFVolume.integrate: color must be ({h}, {w}, 3), got {tuple(color.shape)}"
                )
            col = colors_to_uint8(color).reshape(-1, 3).float()
        depth_flat = depth.reshape(-1)
        tsdf, wvol, cvol = self.tsdf.view(-1), self.weight.view(-1), self.color.view(-1, 3)
        n_vox = tsdf.numel()
        for start in range(0, n_vox, self.chunk):
            idx = torch.arange(start, min(start + self.chunk, n_vox), device=dev)
            pts = self.voxel_centers(idx).T.unsqueeze(0)  # (1, 3, N)
            pix, z = project(transform_points(T_cam_world, pts), K)
            u = torch.floor(pix[0, 0] + 0.5)
            v = torch.floor(pix[0, 1] + 0.5)
            z = z[0, 0]
            ok = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
            pixel = (v.clamp(0, h - 1) * w + u.clamp(0, w - 1)).long()
            d = depth_flat[pixel]
            sdf = d - z
            ok &= torch.isfinite(d) & (d > 0) & (sdf >= -self.trunc)
            if not bool(ok.any()):
                continue
            sel = idx[ok]
            obs = (sdf[ok] / self.trunc).clamp(max=1.0)
            w_old = wvol[sel]
            w_new = w_old + weight
            tsdf[sel] = (tsdf[sel] * w_old + obs * weight) / w_new
            if col is not None:
                cvol[sel] = (cvol[sel] * w_old[:, None] + col[pixel[ok]] * weight) / w_new[:, None]
            wvol[sel] = w_new

    def extract_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fused surface: marching cubes at level 0 over the fully observed cubes.

        Unobserved voxels (weight 0) are set to +1 and every cube with an unobserved
        corner is masked out (see the module docstring). Faces are oriented with their
        normals towards free space (positive TSDF).

        Returns:
            ``(verts, faces, colors)``: ``(V, 3)`` float32 world positions, ``(F, 3)`` int64
            vertex indices and ``(V, 3)`` uint8 colours (of the nearest voxel).

        Raises:
            ValueError: nothing was integrated, or the volume holds no zero crossing.
        """
        from skimage.measure import marching_cubes

        observed = (self.weight > 0).cpu().numpy()
        volume = np.where(observed, self.tsdf.cpu().numpy(), 1.0).astype(np.float32)
        # scikit-image tests its mask at the cube's far corner: the cube spanning voxels
        # (i..i+1, j..j+1, k..k+1) is meshed when mask[i+1, j+1, k+1] is set.
        cube = np.zeros_like(observed)
        cube[1:, 1:, 1:] = (
            observed[:-1, :-1, :-1]
            & observed[1:, :-1, :-1]
            & observed[:-1, 1:, :-1]
            & observed[:-1, :-1, 1:]
            & observed[1:, 1:, :-1]
            & observed[1:, :-1, 1:]
            & observed[:-1, 1:, 1:]
            & observed[1:, 1:, 1:]
        )
        if not cube.any() or not (volume[observed] <= 0).any() or not (volume[observed] > 0).any():
            raise ValueError(
                "TSDFVolume.extract_mesh: no surface in the volume (nothing integrated or no zero crossing)"
            )
        verts, faces, _, _ = marching_cubes(
            volume, level=0.0, mask=cube, gradient_direction="descent", allow_degenerate=False
        )
        idx = np.clip(np.rint(verts).astype(np.int64), 0, np.array(self.dims) - 1)
        colors = (
            colors_to_uint8(self.color[tuple(torch.as_tensor(idx.T, device=self.device))])
            .cpu()
            .numpy()
        )
        world = self.origin.cpu().numpy() + verts.astype(np.float32) * self.voxel_size
        return world.astype(np.float32), faces.astype(np.int64), colors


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
