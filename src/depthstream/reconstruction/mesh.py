"""Mesh files and a quick headless preview image.

PLY export is trimesh's. The preview is a small orthographic z-buffer rasteriser written
here in vectorised PyTorch: matplotlib's ``Poly3DCollection`` sorts polygons (painter's
algorithm, wrong where faces interpenetrate) and takes tens of seconds on a 100k-face
fusion mesh, while this renders one in well under a second on a CPU.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from depthstream.reconstruction.pointcloud import _require_trimesh, _to_numpy, colors_to_uint8


def write_mesh_ply(path: str | Path, verts, faces, colors=None, binary: bool = True) -> Path:
    """Write a triangle mesh (optionally with per-vertex colours) as PLY with trimesh.

    Args:
        path: output ``.ply`` (parent folders are created).
        verts: ``(V, 3)`` vertex positions.
        faces: ``(F, 3)`` vertex indices.
        colors: optional ``(V, 3)`` uint8 (or float ``[0, 1]``) vertex colours.
        binary: binary little-endian PLY (default) or ASCII.

    Returns:
        The path written.
    """
    trimesh = _require_trimesh()
    v = _to_numpy(verts).astype(np.float64).reshape(-1, 3)
    f = _to_numpy(faces).astype(np.int64).reshape(-1, 3)
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise ValueError(
            f"write_mesh_ply: face indices must lie in [0, {v.shape[0]}), got [{f.min()}, {f.max()}]"
        )
    cols = None
    if colors is not None:
        cols = _to_numpy(colors_to_uint8(torch.as_tensor(_to_numpy(colors)))).reshape(-1, 3)
        if cols.shape[0] != v.shape[0]:
            raise ValueError(f"write_mesh_ply: {cols.shape[0]} colours for {v.shape[0]} vertices")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=cols, process=False)
    mesh.export(str(path), file_type="ply", encoding="binary" if binary else "ascii")
    return path


def _view_rotation(elevation_deg: float, azimuth_deg: float) -> Tensor:
    """``R = R_x(elevation) · R_y(azimuth)`` (float64), applied to world points before
    the orthographic projection along +z (x right, y down on the image)."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    Rx = torch.tensor(
        [[1, 0, 0], [0, math.cos(e), -math.sin(e)], [0, math.sin(e), math.cos(e)]],
        dtype=torch.float64,
    )
    Ry = torch.tensor(
        [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]],
        dtype=torch.float64,
    )
    return Rx @ Ry


def rasterize(
    verts_px: Tensor,
    depth: Tensor,
    faces: Tensor,
    face_colors: Tensor,
    size: tuple[int, int],
    background: tuple[int, int, int] = (255, 255, 255),
    max_candidates: int = 1 << 22,
) -> tuple[Tensor, Tensor]:
    """Z-buffer rasterisation of triangles already projected to pixels.

    Pixel ``(x, y)`` has its centre at integer coordinates. A pixel centre inside a
    triangle takes the barycentric interpolation of the triangle's corner colours and
    depth; the nearest (smallest depth) wins. Triangles that cover no pixel centre are
    drawn as one pixel at their centroid, so dense meshes show no pin-holes.

    Args:
        verts_px: ``(V, 2)`` pixel coordinates ``(x, y)``.
        depth: ``(V,)`` depth (larger is farther).
        faces: ``(F, 3)`` vertex indices.
        face_colors: ``(F, 3, 3)`` float RGB in ``[0, 255]`` of each face's three corners.
        size: ``(width, height)`` of the image.
        background: RGB of empty pixels.
        max_candidates: pixel tests evaluated at once (memory bound).

    Returns:
        ``(image, zbuffer)``: ``(H, W, 3)`` uint8 and ``(H, W)`` float (``inf`` where empty).
    """
    width, height = size
    n_pix = width * height
    zbuf = torch.full((n_pix,), math.inf, dtype=torch.float32)
    img = torch.tensor(background, dtype=torch.float32).repeat(n_pix, 1)
    tri = verts_px.to(torch.float64)[faces]  # (F, 3, 2)
    tz = depth.to(torch.float32)[faces]  # (F, 3)
    cols = face_colors.to(torch.float32)
    x, y = tri[..., 0], tri[..., 1]
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    good = area.abs() > 1e-12
    x, y, tz, cols, area = x[good], y[good], tz[good], cols[good], area[good]
    bx0 = torch.ceil(x.min(1).values).clamp(min=0)
    by0 = torch.ceil(y.min(1).values).clamp(min=0)
    ex = torch.floor(x.max(1).values).clamp(max=width - 1) - bx0  # last pixel offsets
    ey = torch.floor(y.max(1).values).clamp(max=height - 1) - by0
    extent = torch.maximum(ex, ey) + 1  # <= 0: covers no pixel centre
    # Barycentric weights are affine in the pixel offset (ox, oy) from (bx0, by0):
    # w_k = A_k·ox + B_k·oy + C_k, computed in local coordinates to stay exact in float32.
    xl, yl = x - bx0[:, None], y - by0[:, None]
    i1, i2 = [1, 2, 0], [2, 0, 1]
    A = ((yl[:, i1] - yl[:, i2]) / area[:, None]).float()
    B = ((xl[:, i2] - xl[:, i1]) / area[:, None]).float()
    C = ((xl[:, i1] * yl[:, i2] - xl[:, i2] * yl[:, i1]) / area[:, None]).float()

    def merge(pixel: Tensor, z: Tensor, rgb: Tensor) -> None:
        best = torch.full((n_pix,), math.inf, dtype=torch.float32)
        best.scatter_reduce_(0, pixel, z, reduce="amin")
        win = (z <= best[pixel]) & (z < zbuf[pixel])
        img[pixel[win]] = rgb[win]
        torch.minimum(zbuf, best, out=zbuf)

    # Triangles that cover no pixel centre: one splat at the centroid.
    tiny = extent <= 0
    if bool(tiny.any()):
        cx = torch.floor(x[tiny].mean(1) + 0.5)
        cy = torch.floor(y[tiny].mean(1) + 0.5)
        ok = (cx >= 0) & (cx < width) & (cy >= 0) & (cy < height)
        merge((cy[ok] * width + cx[ok]).long(), tz[tiny][ok].mean(1), cols[tiny][ok].mean(1))

    side = 1
    max_extent = int(extent.max()) if extent.numel() else 0
    while side // 2 < max_extent:
        bucket = torch.nonzero((extent > side // 2) & (extent <= side)).squeeze(1)
        step = max(1, max_candidates // (side * side))
        oy, ox = torch.meshgrid(
            torch.arange(side, dtype=torch.float32),
            torch.arange(side, dtype=torch.float32),
            indexing="ij",
        )
        ox, oy = ox.reshape(1, 1, -1), oy.reshape(1, 1, -1)
        for s in range(0, bucket.numel(), step):
            f = bucket[s : s + step]
            w = A[f, :, None] * ox + B[f, :, None] * oy + C[f, :, None]  # (n, 3, side²)
            inside = (w >= -1e-6).all(dim=1) & (ox[:, 0] <= ex[f, None]) & (oy[:, 0] <= ey[f, None])
            fi, ci = torch.nonzero(inside, as_tuple=True)
            if fi.numel() == 0:
                continue
            g = f[fi]  # face of each covered pixel
            bary = w[fi, :, ci]  # (M, 3)
            z = (bary * tz[g]).sum(1)
            rgb = (bary[:, :, None] * cols[g]).sum(1)
            pixel = (by0[g] + oy[0, 0, ci]) * width + bx0[g] + ox[0, 0, ci]
            merge(pixel.long(), z, rgb)
        side *= 2
    image = img.round().clamp(0, 255).to(torch.uint8).reshape(height, width, 3)
    return image, zbuf.reshape(height, width)


def render_preview(
    verts,
    faces,
    colors=None,
    path: str | Path | None = None,
    view: tuple[float, float] = (0.0, 0.0),
    size: tuple[int, int] = (640, 480),
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """Render a shaded orthographic preview of a mesh and optionally save it as PNG.

    The mesh is centred, rotated by ``R = R_x(elevation) · R_y(azimuth)`` and viewed along
    +z with x right and y down, so ``view=(0, 0)`` shows a reconstruction in the
    orientation of a camera whose pose is the identity (depthstream's camera convention).
    It is scaled to fill 90% of the image. Faces are lit from the viewer
    (``0.3 + 0.7·|n_z|``, two-sided) and coloured by their vertex colours (light grey
    without colours).

    Args:
        verts: ``(V, 3)`` vertices.
        faces: ``(F, 3)`` vertex indices.
        colors: optional ``(V, 3)`` uint8 (or float ``[0, 1]``) vertex colours.
        path: PNG to write (parent folders are created); ``None`` to only return it.
        view: ``(elevation, azimuth)`` in degrees.
        size: ``(width, height)`` in pixels.
        background: RGB of empty pixels.

    Returns:
        ``(H, W, 3)`` uint8 image.
    """
    v = torch.as_tensor(_to_numpy(verts), dtype=torch.float64).reshape(-1, 3)
    f = torch.as_tensor(_to_numpy(faces).astype(np.int64)).reshape(-1, 3)
    if v.shape[0] == 0 or f.shape[0] == 0:
        raise ValueError("render_preview: the mesh has no vertices or no faces")
    width, height = size
    p = (v - (v.min(0).values + v.max(0).values) / 2) @ _view_rotation(*view).T
    lo, hi = p[:, :2].min(0).values, p[:, :2].max(0).values
    span = (hi - lo).clamp(min=1e-12)
    scale = 0.9 * min((width - 1) / float(span[0]), (height - 1) / float(span[1]))
    centre = (lo + hi) / 2
    px = (p[:, :2] - centre) * scale + torch.tensor(
        [(width - 1) / 2, (height - 1) / 2], dtype=torch.float64
    )
    if colors is None:
        vcol = torch.full((v.shape[0], 3), 200.0, dtype=torch.float64)
    else:
        vcol = colors_to_uint8(torch.as_tensor(_to_numpy(colors)).reshape(-1, 3)).to(torch.float64)
    tri = p[f]
    normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nz = normal[:, 2].abs() / torch.linalg.norm(normal, dim=1).clamp(min=1e-30)
    shade = 0.3 + 0.7 * nz
    image, _ = rasterize(
        px, p[:, 2], f, vcol[f] * shade[:, None, None], (width, height), background
    )
    out = image.numpy()
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(out).save(path)
    return out
