"""TSDF fusion, point clouds, PLY files and the mesh preview."""

import math

import numpy as np
import pytest
import torch

from depthstream.geometry.pose import make_transform
from depthstream.reconstruction import (
    SparseTSDFVolume,
    TSDFVolume,
    bounds_from_frames,
    depth_to_points,
    render_preview,
    write_mesh_ply,
    write_ply_points,
)
from depthstream.reconstruction.mesh import vertex_chamfer

H, W = 48, 64
K = torch.tensor([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
RADIUS = 1.0
VOXEL = 0.05


def look_at(eye, target=(0.0, 0.0, 0.0)) -> torch.Tensor:
    """Camera-to-world pose of a camera at ``eye`` whose +z axis points at ``target``."""
    eye = torch.tensor(eye, dtype=torch.float64)
    z = torch.tensor(target, dtype=torch.float64) - eye
    z = z / z.norm()
    helper = torch.tensor(
        [0.0, -1.0, 0.0] if abs(float(z[1])) < 0.9 else [1.0, 0.0, 0.0], dtype=torch.float64
    )
    x = torch.linalg.cross(helper, z)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    return make_transform(torch.stack([x, y, z], dim=1)[None], eye[None])[0]


def sphere_depth(T_world_cam: torch.Tensor, radius: float = RADIUS) -> torch.Tensor:
    """Analytic z-depth of a sphere at the world origin (0 where the ray misses)."""
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    # rays with z = 1 in the camera, so the ray parameter is the z-depth
    rays = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(K).T
    d = rays @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    a, b, c = (d * d).sum(-1), 2 * (d * o).sum(-1), (o * o).sum() - radius**2
    disc = b * b - 4 * a * c
    t = (-b - torch.sqrt(disc.clamp(min=0))) / (2 * a)  # nearer intersection
    return torch.where(disc > 0, t, torch.zeros_like(t))


@pytest.fixture(scope="module")
def sphere_views():
    eyes = [
        (3 * math.cos(a), 0.8 * (-1) ** k, 3 * math.sin(a))
        for k, a in enumerate(np.linspace(0, 2 * math.pi, 6, endpoint=False))
    ]
    eyes += [(0.0, 3.0, 0.01), (0.0, -3.0, 0.01)]
    poses = [look_at(e) for e in eyes]
    return [sphere_depth(T) for T in poses], poses


def _fuse(depths, poses, colors=None):
    lo, hi = bounds_from_frames(depths, K, poses, margin=4 * VOXEL)
    vol = TSDFVolume.from_bounds(lo, hi, VOXEL)
    for i, (d, T) in enumerate(zip(depths, poses, strict=True)):
        vol.integrate(d, K, T, color=None if colors is None else colors[i])
    return vol


def test_sphere_depth_is_on_sphere(sphere_views):
    depths, poses = sphere_views
    pts, _ = depth_to_points(depths[0], K, poses[0])
    assert pts.shape[0] > 500
    assert torch.allclose(
        pts.norm(dim=1), torch.full((pts.shape[0],), RADIUS, dtype=torch.float64), atol=1e-9
    )


def test_fused_sphere_mesh_is_accurate_and_complete(sphere_views):
    depths, poses = sphere_views
    colors = [torch.full((H, W, 3), 30 * i, dtype=torch.uint8) for i in range(len(depths))]
    vol = _fuse(depths, poses, colors)
    verts, faces, vcol = vol.extract_mesh()
    assert verts.shape[0] > 1000 and faces.shape[1] == 3 and vcol.dtype == np.uint8
    # every vertex lies within two voxels of the true surface
    dist = np.abs(np.linalg.norm(verts, axis=1) - RADIUS)
    assert dist.max() < 2 * VOXEL
    # the visible surface is covered
    samples = torch.cat(
        [depth_to_points(d, K, T, stride=3)[0] for d, T in zip(depths, poses, strict=True)]
    ).float()
    nearest = torch.cdist(samples, torch.from_numpy(verts)).min(dim=1).values
    assert (nearest < 2 * VOXEL).float().mean() > 0.9
    # normals point to free space (outwards)
    tri = verts[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert ((normals * tri.mean(1)).sum(1) > 0).mean() > 0.99
    # colours are averages of the frames' colours
    assert vcol.max() <= 30 * (len(depths) - 1) and np.all(vcol[:, 0] == vcol[:, 1])


def test_single_view_has_no_phantom_surface(sphere_views):
    """Voxels behind the truncation band are unobserved and must not form a surface."""
    depths, poses = sphere_views
    vol = _fuse(depths[:1], poses[:1])
    verts, _, _ = vol.extract_mesh()
    assert np.abs(np.linalg.norm(verts, axis=1) - RADIUS).max() < 2 * VOXEL
    # only the half facing the camera is reconstructed
    eye = poses[0][:3, 3].numpy()
    assert (verts @ eye > 0).all()


def test_running_weighted_average():
    """Two fronto-parallel planes fused with weights 1 and 3 (Curless & Levoy)."""
    h = w = 32
    Kp = torch.tensor([[32.0, 0.0, 15.5], [0.0, 32.0, 15.5], [0.0, 0.0, 1.0]])
    trunc = 0.1
    vol = TSDFVolume(origin=(-0.1, -0.1, 0.8), voxel_size=0.02, dims=(11, 11, 26), trunc=trunc)
    eye = torch.eye(4)
    red = torch.zeros(h, w, 3, dtype=torch.uint8)
    red[..., 0] = 255
    blue = torch.zeros(h, w, 3, dtype=torch.uint8)
    blue[..., 2] = 255
    d1, d2 = 1.0, 1.1
    vol.integrate(torch.full((h, w), d1), Kp, eye, color=red, weight=1.0)
    vol.integrate(torch.full((h, w), d2), Kp, eye, color=blue, weight=3.0)

    z = 0.8 + 0.02 * torch.arange(26, dtype=torch.float64)
    s1, s2 = d1 - z, d2 - z
    v1, v2 = (s1 >= -trunc).double(), 3.0 * (s2 >= -trunc).double()
    expected_w = v1 + v2
    obs1, obs2 = (s1 / trunc).clamp(max=1), (s2 / trunc).clamp(max=1)
    expected = torch.where(
        expected_w > 0, (v1 * obs1 + v2 * obs2) / expected_w.clamp(min=1e-9), torch.ones_like(z)
    )
    assert torch.allclose(vol.weight[5, 5].double(), expected_w, atol=1e-6)
    assert torch.allclose(vol.tsdf[5, 5].double(), expected, atol=1e-5)
    # the same along every voxel column (all inside the frustum)
    assert torch.allclose(vol.tsdf, vol.tsdf[5:6, 5:6].expand_as(vol.tsdf))
    both = (v1 > 0) & (v2 > 0)
    assert torch.allclose(
        vol.color[5, 5][both],
        torch.tensor([63.75, 0.0, 191.25]).expand(int(both.sum()), 3),
        atol=1e-4,
    )
    # the zero crossing sits between the two planes, at the weighted-average depth 1.075
    verts, _, _ = vol.extract_mesh()
    assert np.allclose(verts[:, 2], 1.075, atol=0.01)


def test_extract_mesh_without_data_raises():
    with pytest.raises(ValueError, match="no surface"):
        TSDFVolume((0, 0, 0), 0.1, (4, 4, 4)).extract_mesh()


def test_bounds_enclose_observed_points(sphere_views):
    depths, poses = sphere_views
    lo, hi = bounds_from_frames(depths, K, poses, margin=0.1)
    assert torch.all(lo < -RADIUS + 0.15) and torch.all(lo > -RADIUS - 0.11)
    assert torch.all(hi > RADIUS - 0.15) and torch.all(hi < RADIUS + 0.11)


def test_plane_backprojection_lies_on_plane():
    # world plane n . X = c observed by a tilted camera
    n = torch.tensor([0.2, -0.3, 1.0], dtype=torch.float64)
    n = n / n.norm()
    c = 2.0
    T = look_at((0.3, -0.2, -0.5), target=(0.1, 0.2, 2.0))
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    rays = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(K).T
    depth = (c - n @ T[:3, 3]) / (rays @ T[:3, :3].T @ n)
    depth[0, :5] = 0.0  # invalid pixels are dropped
    color = torch.rand(H, W, 3, generator=torch.Generator().manual_seed(0))
    pts, cols = depth_to_points(depth, K, T, color=color)
    assert pts.shape == (H * W - 5, 3)
    assert torch.allclose(pts @ n, torch.full((pts.shape[0],), c, dtype=torch.float64), atol=1e-9)
    assert torch.equal(cols, (color * 255).round().to(torch.uint8).reshape(-1, 3)[5:])
    # stride keeps every other pixel of the full cloud
    sub, sub_cols = depth_to_points(depth, K, T, color=color, stride=2)
    valid = depth.reshape(-1) > 0
    rank = valid.long().cumsum(0) - 1  # row of each valid pixel in the full cloud
    kept = torch.arange(H * W).reshape(H, W)[::2, ::2].reshape(-1)
    kept = kept[valid[kept]]
    assert torch.equal(sub, pts[rank[kept]]) and torch.equal(sub_cols, cols[rank[kept]])


def test_ply_files_read_back(tmp_path, sphere_views):
    trimesh = pytest.importorskip("trimesh")
    depths, poses = sphere_views
    pts, _ = depth_to_points(depths[0], K, poses[0])
    cols = torch.randint(
        0, 256, (pts.shape[0], 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0)
    )
    cloud = trimesh.load(write_ply_points(tmp_path / "cloud.ply", pts, cols))
    assert len(cloud.vertices) == pts.shape[0]
    assert np.allclose(cloud.vertices, pts.numpy(), atol=1e-6)
    assert np.array_equal(np.asarray(cloud.colors)[:, :3], cols.numpy())

    verts, faces, vcol = _fuse(depths[:2], poses[:2]).extract_mesh()
    mesh = trimesh.load(
        write_mesh_ply(tmp_path / "mesh" / "m.ply", verts, faces, vcol), process=False
    )
    assert len(mesh.vertices) == len(verts) and len(mesh.faces) == len(faces)
    assert np.array_equal(mesh.faces, faces)
    assert np.array_equal(mesh.visual.vertex_colors[:, :3], vcol)


def test_render_preview_zbuffer(tmp_path):
    from PIL import Image

    # a small red square in front of a larger blue one, both facing the viewer (+z away)
    def square(half, z):
        v = np.array(
            [[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]],
            dtype=np.float64,
        )
        return v, np.array([[0, 1, 2], [0, 2, 3]])

    v1, f1 = square(0.5, 1.0)
    v2, f2 = square(1.0, 2.0)
    verts = np.concatenate([v2, v1])
    faces = np.concatenate([f2, f1 + 4])
    colors = np.array([[0, 0, 255]] * 4 + [[255, 0, 0]] * 4, dtype=np.uint8)
    img = render_preview(verts, faces, colors, tmp_path / "p.png", size=(101, 81))
    assert np.array_equal(np.asarray(Image.open(tmp_path / "p.png")), img)
    assert tuple(img[40, 50]) == (255, 0, 0)  # centre: the near square wins
    assert tuple(img[40, 15]) == (0, 0, 255)  # outside the near square: the far one
    assert tuple(img[0, 0]) == (255, 255, 255)  # background (square fills 90% of height)
    # drawing order does not matter
    img2 = render_preview(
        np.concatenate([v1, v2]), np.concatenate([f1, f2 + 4]), colors[::-1].copy(), size=(101, 81)
    )
    assert np.array_equal(img, img2)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_fusion_matches_cpu(sphere_views):
    depths, poses = sphere_views
    lo, hi = bounds_from_frames(depths, K, poses, margin=4 * VOXEL)
    cpu, gpu = (
        TSDFVolume.from_bounds(lo, hi, VOXEL),
        TSDFVolume.from_bounds(lo, hi, VOXEL, device="cuda"),
    )
    for d, T in zip(depths, poses, strict=True):
        cpu.integrate(d, K, T)
        gpu.integrate(d.cuda(), K.cuda(), T.cuda())
    assert gpu.tsdf.is_cuda
    # float32 rounding may move a voxel's nearest pixel at a pixel boundary: allow a few
    same = gpu.weight.cpu() == cpu.weight
    assert same.float().mean() > 0.999
    assert torch.allclose(gpu.tsdf.cpu()[same], cpu.tsdf[same], atol=1e-3)


# -- the sparse (voxel-block) volume ------------------------------------------------------


def _fuse_sparse_and_dense(depths, poses, colors=None, **kwargs):
    """The same frames fused into a dense box and a sparse volume on the same lattice."""
    dense = _fuse(depths, poses, colors)
    sparse = SparseTSDFVolume(VOXEL, origin=dense.origin, **kwargs)
    for i, (d, T) in enumerate(zip(depths, poses, strict=True)):
        sparse.integrate(d, K, T, color=None if colors is None else colors[i])
    return dense, sparse


def _lattice(vol: TSDFVolume) -> torch.Tensor:
    """``(N, 3)`` integer indices of every voxel of a dense box."""
    axes = [torch.arange(n) for n in vol.dims]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_sparse_mesh_equals_dense_mesh(sphere_views):
    """Same lattice, same rule: the voxels both volumes hold agree, and the meshes are
    within 0.1 voxel (chamfer) while the sparse volume holds a fraction of the box."""
    depths, poses = sphere_views
    colors = [torch.full((H, W, 3), 30 * i, dtype=torch.uint8) for i in range(len(depths))]
    dense, sparse = _fuse_sparse_and_dense(depths, poses, colors)
    tsdf, weight, color = sparse.lookup(_lattice(dense))
    dw, dt = dense.weight.reshape(-1), dense.tsdf.reshape(-1)
    assert not bool(((weight > 0) & (dw == 0)).any())  # nothing the box did not see
    held = weight > 0
    # a frame fuses only the blocks near its own points: a voxel of another frame's block
    # that it sees as free space is not updated (rare on this scene)
    same = held & (weight == dw)
    assert same.sum() > 0.99 * held.sum()
    assert torch.allclose(tsdf[same], dt[same], atol=1e-5)
    assert torch.allclose(color[same], dense.color.reshape(-1, 3)[same], atol=1e-3)
    # the surface band is held: every dense voxel with |tsdf| < 0.5 is in the sparse volume
    band = (dw > 0) & (dt.abs() < 0.5)
    assert bool(held[band].all())
    verts_d, faces_d, _ = dense.extract_mesh()
    verts_s, faces_s, col_s = sparse.extract_mesh()
    chamfer, _ = vertex_chamfer(verts_s, verts_d)
    assert chamfer < 0.1 * VOXEL
    assert abs(len(faces_s) - len(faces_d)) < 0.01 * len(faces_d)
    assert faces_s.max() < len(verts_s) and col_s.shape == verts_s.shape
    # seams are welded: no two vertices closer than 1e-3 voxel
    q = np.rint(verts_s / (1e-3 * VOXEL)).astype(np.int64)
    assert len(np.unique(q, axis=0)) == len(verts_s)
    assert sparse.num_voxels < 0.9 * dense.num_voxels


def test_sparse_allocates_exactly_the_truncation_band(sphere_views):
    """The blocks are exactly those holding a voxel within trunc (per axis) of a
    back-projected point: brute force over every voxel of the region."""
    depths, poses = sphere_views
    origin = torch.tensor([0.013, -0.021, 0.007])  # no point on a box face (checked below)
    vol = SparseTSDFVolume(VOXEL, origin=origin)
    for d, T in zip(depths[:2], poses[:2], strict=True):
        vol.integrate(d, K, T)
    pts = torch.cat(
        [depth_to_points(d, K, T)[0] for d, T in zip(depths[:2], poses[:2], strict=True)]
    )
    q = (pts - origin.double()) / VOXEL  # lattice units
    r = vol.trunc / VOXEL
    for shift in (-r, r):  # the scene is unambiguous in float32: no point near a face
        frac = (q + shift) - torch.round(q + shift)
        assert float(frac.abs().min()) > 1e-4
    lo = torch.floor(q.min(0).values - r).long() - 1
    hi = torch.ceil(q.max(0).values + r).long() + 1
    axes = [torch.arange(int(a), int(b) + 1) for a, b in zip(lo, hi, strict=True)]
    ijk = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    near = torch.zeros(ijk.shape[0], dtype=torch.bool)
    for s in range(0, ijk.shape[0], 8192):  # Chebyshev distance of each voxel to the points
        dist = torch.cdist(ijk[s : s + 8192].double(), q, p=float("inf")).min(1).values
        near[s : s + 8192] = dist <= r
    expected = torch.unique(torch.div(ijk[near], vol.block_size, rounding_mode="floor"), dim=0)
    got = torch.unique(vol.block_coords, dim=0)
    assert got.shape[0] == vol.num_blocks  # no block allocated twice
    assert torch.equal(got, expected)


@pytest.mark.parametrize("kernel", ["auto", "torch"])
@pytest.mark.parametrize("r_voxels", [0.5, 1.3, 2.0, 4.0])
def test_sparse_block_bitmap_equals_the_general_block_search(r_voxels, kernel):
    """The bitmap search of a frame's blocks (one or two blocks per axis per point) gives
    exactly the blocks of the general search (every block of each point's box, sorted
    unique keys), on points placed anywhere, on block faces too."""
    gen = torch.Generator().manual_seed(0)
    vol = SparseTSDFVolume(VOXEL, trunc=r_voxels * VOXEL, kernel=kernel)
    q = torch.rand(3, 2000, generator=gen, dtype=torch.float64) * 60 - 30  # lattice units
    q[:, :200] = torch.round(q[:, :200])  # on voxel centres: boxes end on exact integers
    q = q.float()
    expected = vol._blocks_near_grid(q)
    got = vol._blocks_near_bitmap(q / vol.block_size)
    assert torch.equal(got, expected)


@pytest.mark.parametrize("kernel", ["auto", "torch"])
def test_sparse_fusion_of_voxels_behind_the_camera(kernel):
    """A wall three voxels in front of the camera: the frame's blocks reach behind the
    camera, and those voxels stay unobserved, while every voxel both volumes hold agrees
    with the dense box."""
    depth = torch.full((H, W), 3 * VOXEL, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    lo = torch.tensor([-20 * VOXEL, -20 * VOXEL, -16 * VOXEL])
    dense = TSDFVolume.from_bounds(lo, -lo, VOXEL)
    dense.integrate(depth, K, T)
    sparse = SparseTSDFVolume(VOXEL, origin=dense.origin, kernel=kernel)
    sparse.integrate(depth, K, T)
    ijk = sparse.block_coords.repeat_interleave(sparse.block_size**3, 0) * sparse.block_size
    ijk = ijk + sparse._local.repeat(sparse.num_blocks, 1)
    z = dense.origin[2] + ijk[:, 2] * VOXEL
    assert bool((z <= 0).any())  # the blocks do reach behind the camera
    tsdf, weight, _ = sparse.lookup(ijk)
    assert not bool((weight[z <= 0] > 0).any())
    inside = ((ijk >= 0) & (ijk < torch.tensor(dense.dims))).all(1)
    flat = (ijk[:, 0] * dense.dims[1] + ijk[:, 1]) * dense.dims[2] + ijk[:, 2]
    flat = flat[inside]
    assert torch.equal(weight[inside], dense.weight.reshape(-1)[flat])
    assert torch.allclose(tsdf[inside], dense.tsdf.reshape(-1)[flat], atol=1e-5)
    assert int((weight > 0).sum()) > 100  # (the image sees few voxels this near)


def test_sparse_compiled_kernel_equals_the_tensor_path(sphere_views):
    """The compiled CPU loop (tsdf_kernels, where Numba is installed) and the tensor path
    fuse the same frames into the same blocks with the same weights, tsdf and colours (the
    same float32 operations; torch's vectorised lerp may round differently by an ulp)."""
    pytest.importorskip("numba", reason="the compiled kernel needs Numba")
    depths, poses = sphere_views
    colors = [torch.full((H, W, 3), 30 * i, dtype=torch.uint8) for i in range(len(depths))]
    vols = [SparseTSDFVolume(VOXEL, kernel=k) for k in ("auto", "torch")]
    assert vols[0]._kernel is not None and vols[1]._kernel is None
    for vol in vols:
        for d, T, c in zip(depths, poses, colors, strict=True):
            vol.integrate(d, K, T, color=c, weight=0.7)
    fast, ref = vols
    assert torch.equal(fast.block_coords, ref.block_coords)
    assert torch.equal(fast.weight, ref.weight)
    assert int((ref.weight > 0).sum()) > 10_000
    assert torch.allclose(fast.tsdf, ref.tsdf, atol=1e-6, rtol=0)
    assert torch.allclose(fast.color, ref.color, atol=1e-4, rtol=0)


def test_sparse_memory_follows_the_surface_not_the_box(sphere_views):
    """Two spheres 20 or 40 blocks apart: the box doubles, the blocks stay the same ones."""
    depths, poses = sphere_views

    def two_spheres(blocks_apart: int) -> SparseTSDFVolume:
        vol = SparseTSDFVolume(VOXEL)
        shift = torch.eye(4, dtype=torch.float64)
        shift[0, 3] = blocks_apart * vol.block_size * VOXEL
        for d, T in zip(depths[:3], poses[:3], strict=True):
            vol.integrate(d, K, T)
            vol.integrate(d, K, shift @ T)  # the same view of a sphere moved along x
        return vol

    near, far = two_spheres(20), two_spheres(40)
    assert near.num_blocks == far.num_blocks and near.nbytes == far.nbytes
    moved = far.block_coords.clone()
    moved[moved[:, 0] > 30, 0] -= 20  # the far sphere's blocks, moved back by 20 blocks
    key = lambda c: set(map(tuple, c.tolist()))  # noqa: E731
    assert key(moved) == key(near.block_coords)
    box = lambda v: float(v.block_coords[:, 0].max() - v.block_coords[:, 0].min())  # noqa: E731
    assert box(far) > 1.6 * box(near)


def test_open3d_scalable_volume_agrees(sphere_views):
    """Open3D 0.19's ScalableTSDFVolume on the same voxels and truncation (reference:
    isl-org/Open3D cpp/open3d/pipelines/integration/ScalableTSDFVolume.cpp, Integrate,
    and UniformTSDFVolume.cpp, IntegrateWithDepthToCameraDistanceMultiplier: voxel
    centres at (i + ½)·voxel, nearest pixel, sdf along the ray, running average)."""
    o3d = pytest.importorskip(
        "open3d", reason="Open3D is optional (pip install 'depthstream[bench]')"
    )
    depths, poses = sphere_views
    ours = SparseTSDFVolume(VOXEL, origin=(VOXEL / 2,) * 3)  # Open3D's voxel centres
    theirs = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=VOXEL,
        sdf_trunc=4 * VOXEL,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
    )
    verts, ref = _fuse_both(o3d, ours, theirs, depths, poses)
    chamfer, _ = vertex_chamfer(verts, ref)
    assert chamfer < 0.05 * VOXEL
    assert abs(len(verts) - len(ref)) < 0.01 * len(ref)


def test_sparse_volume_bad_input():
    with pytest.raises(ValueError, match="no surface"):
        SparseTSDFVolume(0.1).extract_mesh()
    with pytest.raises(ValueError, match="voxel_size must be > 0"):
        SparseTSDFVolume(0.0)
    with pytest.raises(ValueError, match="block_size must be an integer >= 2"):
        SparseTSDFVolume(0.1, block_size=1)
    vol = SparseTSDFVolume(0.1)
    with pytest.raises(ValueError, match=r"depth must be \(H, W\)"):
        vol.integrate(torch.ones(2, 3, 4), K, torch.eye(4))
    vol.integrate(torch.zeros(H, W), K, torch.eye(4))  # no valid depth: nothing allocated
    assert vol.num_blocks == 0


def test_sparse_volume_rejects_an_unknown_kernel():
    with pytest.raises(ValueError, match="kernel must be auto or torch"):
        SparseTSDFVolume(0.1, kernel="numba")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_sparse_fusion_matches_cpu(sphere_views):
    depths, poses = sphere_views
    cpu, gpu = SparseTSDFVolume(VOXEL), SparseTSDFVolume(VOXEL, device="cuda")
    for d, T in zip(depths, poses, strict=True):
        cpu.integrate(d, K, T)
        gpu.integrate(d.cuda(), K.cuda(), T.cuda())
    assert gpu.tsdf.is_cuda and gpu.num_blocks == cpu.num_blocks
    ijk = cpu.block_coords.repeat_interleave(cpu.block_size**3, 0) * cpu.block_size
    ijk = ijk + cpu._local.repeat(cpu.num_blocks, 1)
    t_c, w_c, _ = cpu.lookup(ijk)
    t_g, w_g, _ = gpu.lookup(ijk.cuda())
    same = w_g.cpu() == w_c
    assert same.float().mean() > 0.999
    assert torch.allclose(t_g.cpu()[same], t_c[same], atol=1e-3)
    chamfer, _ = vertex_chamfer(gpu.extract_mesh()[0], cpu.extract_mesh()[0])
    assert chamfer < 0.01 * VOXEL


def test_dense_compiled_kernel_equals_the_tensor_path(sphere_views):
    """The dense box fuses with the same rule as the sparse blocks (fuse_frame): its
    compiled CPU loop (tsdf_kernels.fuse_blocks over rows of voxel columns) and the
    tensor path (fuse_rows) give the same weights, tsdf and colours voxel by voxel."""
    pytest.importorskip("numba", reason="the compiled kernel needs Numba")
    depths, poses = sphere_views
    colors = [torch.full((H, W, 3), 30 * i, dtype=torch.uint8) for i in range(len(depths))]
    lo, hi = bounds_from_frames(depths, K, poses, margin=4 * VOXEL)
    vols = [TSDFVolume.from_bounds(lo, hi, VOXEL, kernel=k) for k in ("auto", "torch")]
    assert vols[0]._compiled and not vols[1]._compiled
    for vol in vols:
        for d, T, c in zip(depths, poses, colors, strict=True):
            vol.integrate(d, K, T, color=c, weight=0.7)
    fast, ref = vols
    assert torch.equal(fast.weight, ref.weight)
    assert int((ref.weight > 0).sum()) > 10_000
    assert torch.allclose(fast.tsdf, ref.tsdf, atol=1e-6, rtol=0)
    assert torch.allclose(fast.color, ref.color, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="kernel must be auto or torch"):
        TSDFVolume((0, 0, 0), 0.1, (4, 4, 4), kernel="numba")


@pytest.mark.parametrize("stride", [1, 3])
def test_sparse_compiled_block_search_equals_the_tensor_path(sphere_views, stride):
    """One compiled pass over the pixels (tsdf_kernels.pixel_block_bounds and
    boxes_to_blocks) finds exactly the blocks of the tensor path (back-projected points,
    bitmap search), with invalid pixels (0, negative, NaN, inf) skipped."""
    pytest.importorskip("numba", reason="the compiled kernel needs Numba")
    from depthstream.reconstruction.tsdf import prepare_frame

    depths, poses = sphere_views
    depth = depths[2].clone()
    depth[::7, ::5] = 0.0
    depth[3::11, 1::3] = float("nan")
    depth[5::13, 2::7] = float("inf")
    depth[1::17, ::4] = -1.0
    origin = torch.tensor([0.013, -0.021, 0.007])
    fast, ref = (
        SparseTSDFVolume(VOXEL, origin=origin, alloc_stride=stride, kernel=k)
        for k in ("auto", "torch")
    )
    frame = prepare_frame(depth, K, poses[2], None, fast.device, "test")
    got = fast._frame_blocks_compiled(frame)
    expected = ref._blocks_near_bitmap(ref._lattice_points(frame, VOXEL * ref.block_size))
    assert expected.shape[0] > 20
    assert torch.equal(got, expected)


def test_sparse_compiled_index_equals_the_tensor_path():
    """Block look-up and insertion in the sorted key index (tsdf_kernels.find_keys and
    merge_keys) give the tensor path's slots, keys and key order, batch after batch."""
    pytest.importorskip("numba", reason="the compiled kernel needs Numba")
    gen = torch.Generator().manual_seed(1)
    fast, ref = (SparseTSDFVolume(VOXEL, kernel=k) for k in ("auto", "torch"))
    for _ in range(4):  # overlapping batches: some blocks are found, some inserted
        coords = torch.unique(torch.randint(-6, 6, (150, 3), generator=gen), dim=0)
        coords = coords[torch.randperm(coords.shape[0], generator=gen)]  # any order
        slots = fast.allocate(coords)
        assert torch.equal(slots, ref.allocate(coords))
        assert torch.equal(fast._keys, ref._keys) and torch.equal(fast._slots, ref._slots)
        assert torch.equal(fast.block_coords, ref.block_coords)
        assert torch.equal(fast.block_coords[slots], coords)
    assert bool((fast._keys[1:] > fast._keys[:-1]).all())
    assert 150 < fast.num_blocks < 4 * 150


def test_open3d_uniform_volume_agrees_with_the_dense_box(sphere_views):
    """Open3D 0.19's UniformTSDFVolume on the same voxels and truncation (reference:
    isl-org/Open3D cpp/open3d/pipelines/integration/UniformTSDFVolume.cpp,
    IntegrateWithDepthToCameraDistanceMultiplier and ExtractTriangleMesh: voxel centres at
    origin + (i + ½)·voxel, nearest pixel, running average, only cubes with all eight
    weights > 0 meshed). Open3D scales the sdf by the ray's length per unit z, which moves
    the values but not the zero crossing: the meshes agree to a small fraction of a voxel."""
    o3d = pytest.importorskip(
        "open3d", reason="Open3D is optional (pip install 'depthstream[bench]')"
    )
    depths, poses = sphere_views
    res, corner = 56, -1.4  # a cube of 56 voxels from -1.4 on every axis
    ours = TSDFVolume((corner + VOXEL / 2,) * 3, VOXEL, (res, res, res))
    theirs = o3d.pipelines.integration.UniformTSDFVolume(
        length=res * VOXEL,
        resolution=res,
        sdf_trunc=4 * VOXEL,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=np.full((3, 1), corner),
    )
    verts, ref = _fuse_both(o3d, ours, theirs, depths, poses)
    chamfer, _ = vertex_chamfer(verts, ref)
    assert chamfer < 0.02 * VOXEL  # measured 0.010
    assert abs(len(verts) - len(ref)) < 0.01 * len(ref)


def _fuse_both(o3d, ours, theirs, depths, poses):
    """Fuse the same depth maps into our volume and an Open3D volume; return both meshes' vertices.

    Open3D takes metric float depth (``depth_scale=1``, no truncation) and the world-to-camera
    extrinsic, the inverse of our camera-to-world ``T``.
    """
    intr = o3d.camera.PinholeCameraIntrinsic(
        W, H, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    )
    for d, T in zip(depths, poses, strict=True):
        ours.integrate(d, K, T)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.zeros((H, W, 3), np.uint8)),
            o3d.geometry.Image(np.ascontiguousarray(d.numpy().astype(np.float32))),
            depth_scale=1.0,
            depth_trunc=1e6,
            convert_rgb_to_intensity=False,
        )
        theirs.integrate(rgbd, intr, np.linalg.inv(T.numpy()))
    verts, _, _ = ours.extract_mesh()
    return verts, np.asarray(theirs.extract_triangle_mesh().vertices)
