"""Mesh files and a quick headless preview image.

PLY export is trimesh's. The preview is a small orthographic z-buffer rasteriser written
here in vectorised PyTorch: matplotlib's ``Poly3DCollection`` sorts polygons (painter's
algorithm, wrong where faces interpenetrate) and takes tens of seconds on a 100k-face
fusion mesh, while this renders one in well under a second on a CPU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
    tris = _setup_triangles(verts_px, depth, faces, face_colors, width, height)
    _splat_tiny_triangles(tris, zbuf, img, width, height)
    _fill_triangles(tris, zbuf, img, width, max_candidates)
    image = img.round().clamp(0, 255).to(torch.uint8).reshape(height, width, 3)
    return image, zbuf.reshape(height, width)


@dataclass
class _Triangles:
    """Non-degenerate projected triangles, ``(F,)`` or ``(F, 3)`` each: corner pixel
    coordinates ``x``, ``y`` (float64), depths ``tz``, colours ``cols`` ``(F, 3, 3)``, the
    first covered pixel ``(bx0, by0)``, the last pixel offsets ``ex``, ``ey`` from it, the
    square ``extent`` (``<= 0``: no pixel centre covered) and the barycentric planes
    ``w_k = A_k·ox + B_k·oy + C_k`` in the pixel offset ``(ox, oy)`` from ``(bx0, by0)``."""

    x: Tensor
    y: Tensor
    tz: Tensor
    cols: Tensor
    bx0: Tensor
    by0: Tensor
    ex: Tensor
    ey: Tensor
    extent: Tensor
    A: Tensor
    B: Tensor
    C: Tensor


def _setup_triangles(
    verts_px: Tensor, depth: Tensor, faces: Tensor, face_colors: Tensor, width: int, height: int
) -> _Triangles:
    """Drop degenerate faces and compute each face's pixel box and barycentric planes (in
    local coordinates relative to the box corner, to stay exact in float32)."""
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
    xl, yl = x - bx0[:, None], y - by0[:, None]
    i1, i2 = [1, 2, 0], [2, 0, 1]
    A = ((yl[:, i1] - yl[:, i2]) / area[:, None]).float()
    B = ((xl[:, i2] - xl[:, i1]) / area[:, None]).float()
    C = ((xl[:, i1] * yl[:, i2] - xl[:, i2] * yl[:, i1]) / area[:, None]).float()
    return _Triangles(x, y, tz, cols, bx0, by0, ex, ey, extent, A, B, C)


def _merge(zbuf: Tensor, img: Tensor, pixel: Tensor, z: Tensor, rgb: Tensor) -> None:
    """Z-test fragments ``(M,)`` at flat ``pixel`` indices into ``zbuf`` ``(P,)`` and ``img``
    ``(P, 3)`` in place: per pixel the nearest fragment wins if it beats the buffer."""
    best = torch.full((zbuf.numel(),), math.inf, dtype=torch.float32)
    best.scatter_reduce_(0, pixel, z, reduce="amin")
    win = (z <= best[pixel]) & (z < zbuf[pixel])
    img[pixel[win]] = rgb[win]
    torch.minimum(zbuf, best, out=zbuf)


def _splat_tiny_triangles(
    t: _Triangles, zbuf: Tensor, img: Tensor, width: int, height: int
) -> None:
    """Triangles that cover no pixel centre: one fragment at the centroid (mean depth and
    colour), so dense meshes show no pin-holes."""
    tiny = t.extent <= 0
    if bool(tiny.any()):
        cx = torch.floor(t.x[tiny].mean(1) + 0.5)
        cy = torch.floor(t.y[tiny].mean(1) + 0.5)
        ok = (cx >= 0) & (cx < width) & (cy >= 0) & (cy < height)
        pixel = (cy[ok] * width + cx[ok]).long()
        _merge(zbuf, img, pixel, t.tz[tiny][ok].mean(1), t.cols[tiny][ok].mean(1))


def _fill_triangles(
    t: _Triangles, zbuf: Tensor, img: Tensor, width: int, max_candidates: int
) -> None:
    """Covered pixel centres of every triangle, tested in buckets of equal power-of-two
    square size (at most ``max_candidates`` pixel tests at once), barycentric depth and
    colour merged into the buffers."""
    side = 1
    max_extent = int(t.extent.max()) if t.extent.numel() else 0
    while side // 2 < max_extent:
        bucket = torch.nonzero((t.extent > side // 2) & (t.extent <= side)).squeeze(1)
        step = max(1, max_candidates // (side * side))
        oy, ox = torch.meshgrid(
            torch.arange(side, dtype=torch.float32),
            torch.arange(side, dtype=torch.float32),
            indexing="ij",
        )
        ox, oy = ox.reshape(1, 1, -1), oy.reshape(1, 1, -1)
        for s in range(0, bucket.numel(), step):
            f = bucket[s : s + step]
            w = t.A[f, :, None] * ox + t.B[f, :, None] * oy + t.C[f, :, None]  # (n, 3, side²)
            inside = (
                (w >= -1e-6).all(dim=1) & (ox[:, 0] <= t.ex[f, None]) & (oy[:, 0] <= t.ey[f, None])
            )
            fi, ci = torch.nonzero(inside, as_tuple=True)
            if fi.numel() == 0:
                continue
            g = f[fi]  # face of each covered pixel
            bary = w[fi, :, ci]  # (M, 3)
            z = (bary * t.tz[g]).sum(1)
            rgb = (bary[:, :, None] * t.cols[g]).sum(1)
            pixel = (t.by0[g] + oy[0, 0, ci]) * width + t.bx0[g] + ox[0, 0, ci]
            _merge(zbuf, img, pixel.long(), z, rgb)
        side *= 2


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


def cube_mask(observed: np.ndarray) -> np.ndarray:
    """Marching-cubes mask of the cubes whose eight corners are all observed.

    scikit-image tests its mask at a cube's far corner: the cube spanning samples
    ``(i..i+1, j..j+1, k..k+1)`` is meshed when ``mask[i+1, j+1, k+1]`` is set. Leading
    axes are batch axes (one independent grid each, e.g. one voxel block with its
    1-voxel overlap), so no cube spans two grids once they are stacked along axis 0.

    Args:
        observed: ``(..., X, Y, Z)`` bool, True where a voxel holds an observation.

    Returns:
        ``(..., X, Y, Z)`` bool (False on every grid's first slice along each axis).
    """
    o = observed
    cube = np.zeros_like(o)
    cube[..., 1:, 1:, 1:] = (
        o[..., :-1, :-1, :-1]
        & o[..., 1:, :-1, :-1]
        & o[..., :-1, 1:, :-1]
        & o[..., :-1, :-1, 1:]
        & o[..., 1:, 1:, :-1]
        & o[..., 1:, :-1, 1:]
        & o[..., :-1, 1:, 1:]
        & o[..., 1:, 1:, 1:]
    )
    return cube


def marching_cubes_observed(
    tsdf: np.ndarray, observed: np.ndarray, what: str, cube: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a TSDF grid, meshed only over fully observed cubes.

    Unobserved voxels are set to +1 and masked out with :func:`cube_mask` (a voxel
    behind the truncation band is never observed; letting marching cubes see it would
    create a phantom surface one truncation distance behind the real one). Faces are
    oriented with their normals towards free space (positive TSDF).

    Args:
        tsdf: ``(X, Y, Z)`` float TSDF.
        observed: ``(X, Y, Z)`` bool.
        what: the caller's name, for the error message.
        cube: the cubes to mesh (:func:`cube_mask`'s convention); default
            ``cube_mask(observed)``.

    Returns:
        ``(verts, faces)``: ``(V, 3)`` float32 grid coordinates and ``(F, 3)`` int64
        vertex indices.

    Raises:
        ValueError: no fully observed cube, or no zero crossing among observed voxels.
    """
    from skimage.measure import marching_cubes

    volume = np.where(observed, tsdf, 1.0).astype(np.float32)
    cube = cube_mask(observed) if cube is None else cube
    values = volume[observed]
    if not cube.any() or not (values <= 0).any() or not (values > 0).any():
        raise ValueError(
            f"{what}: no surface in the volume (nothing integrated or no zero crossing)"
        )
    verts, faces, _, _ = marching_cubes(
        volume, level=0.0, mask=cube, gradient_direction="descent", allow_degenerate=False
    )
    return verts.astype(np.float32), faces.astype(np.int64)


def marching_cubes_blocks(
    tsdf: np.ndarray, observed: np.ndarray, what: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`marching_cubes_observed` of many small grids (voxel blocks) in one call.

    The ``N`` grids are tiled into a near-cubic 3D arrangement (so grid coordinates stay
    as small as a dense volume's and keep float32 precision); :func:`cube_mask` leaves
    out every cube spanning two tiles, so each grid is meshed on its own.

    Args:
        tsdf: ``(N, m, m, m)`` float TSDF.
        observed: ``(N, m, m, m)`` bool.
        what: the caller's name, for the error message.

    Returns:
        ``(grid, local, faces)``: ``(V,)`` int64 grid of each vertex, ``(V, 3)`` float64
        vertex coordinates inside its grid and ``(F, 3)`` int64 vertex indices.
    """
    n, m = tsdf.shape[0], tsdf.shape[1]
    gx = gy = max(1, math.ceil(n ** (1 / 3)))
    gz = math.ceil(n / (gx * gy))
    pad = gx * gy * gz - n

    def tile(a: np.ndarray, fill) -> np.ndarray:
        a = np.concatenate([a, np.full((pad, m, m, m), fill, a.dtype)]) if pad else a
        a = a.reshape(gx, gy, gz, m, m, m).transpose(0, 3, 1, 4, 2, 5)
        return a.reshape(gx * m, gy * m, gz * m)

    verts, faces = marching_cubes_observed(
        tile(tsdf, 1.0), tile(observed, False), what, cube=tile(cube_mask(observed), False)
    )
    t = np.floor(verts / m).astype(np.int64)
    local = verts.astype(np.float64) - t * m
    return (t[:, 0] * gy + t[:, 1]) * gz + t[:, 2], local, faces


def weld_vertices(
    verts: np.ndarray, faces: np.ndarray, tol: float = 1e-3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than about ``tol`` (e.g. the copies two voxel blocks make of
    a vertex on their seam, equal up to float32 rounding) and drop the faces that collapse.

    Vertices are merged when they round to the same point of a grid of spacing ``tol``.

    Args:
        verts: ``(V, 3)`` vertices (in voxel units for the default ``tol``).
        faces: ``(F, 3)`` indices into ``verts``.
        tol: merge distance.

    Returns:
        ``(unique_verts, faces, first)``: ``(U, 3)`` vertices in order of first use,
        ``(F', 3)`` re-indexed faces without collapsed ones and ``(U,)`` the index in
        ``verts`` of each kept vertex.
    """
    q = np.rint(verts / tol).astype(np.int64)
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # keep the marching-cubes order (deterministic files)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    kept = first[order]
    f = rank[inverse.reshape(-1)][faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return verts[kept], f, kept


def vertex_chamfer(verts_a, verts_b) -> tuple[float, float]:
    """Symmetric chamfer distance between two vertex sets.

    Each vertex's distance to the nearest vertex of the other set (scipy's k-d tree);
    the chamfer is the mean of the two directions' mean distances.

    Args:
        verts_a: ``(A, 3)`` vertices.
        verts_b: ``(B, 3)`` vertices.

    Returns:
        ``(chamfer, hausdorff)``: the symmetric mean and the largest nearest-vertex
        distance in either direction (in the vertices' unit).
    """
    from scipy.spatial import cKDTree

    a = _to_numpy(verts_a).astype(np.float64).reshape(-1, 3)
    b = _to_numpy(verts_b).astype(np.float64).reshape(-1, 3)
    if a.shape[0] == 0 or b.shape[0] == 0:
        raise ValueError("vertex_chamfer: both vertex sets must be non-empty")
    d_ab = cKDTree(b).query(a)[0]
    d_ba = cKDTree(a).query(b)[0]
    return 0.5 * (float(d_ab.mean()) + float(d_ba.mean())), float(max(d_ab.max(), d_ba.max()))
