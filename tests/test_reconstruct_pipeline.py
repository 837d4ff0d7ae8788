"""The reconstruct pipeline on an analytic scene: a camera moving inside a textured box room.

Depth is the exact ray-plane intersection (numpy), so the true surface is known: the box
boundary, whose distance is the box's signed distance function.
"""

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from depthstream.data.formats import open_layout
from depthstream.data.synth.renderer import RenderedSequence
from depthstream.data.synth.writers import write_scared
from depthstream.evaluation.trajectory import read_tum
from depthstream.geometry.pose import pose_from_euler
from depthstream.reconstruction import depth_to_points
from depthstream.reconstruction.pipeline import (
    ReconstructionOutputs,
    default_voxel_size,
    reconstruct_from_layout,
    reconstruct_sequence,
)

H, W = 48, 64
K = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])
HALF = np.array([100.0, 75.0, 150.0])  # half extents of the room (mm), centred at the origin
NUM_FRAMES = 5
VOXEL = 5.0
RUN = dict(voxel_size=VOXEL, device="cpu", progress=False, preview_size=(160, 120))


def room_poses(n: int) -> np.ndarray:
    """``(n, 4, 4)`` T_world_cam: moving forward and sideways while turning (yaw, pitch, roll)."""
    i = torch.arange(n, dtype=torch.float64)
    angles = torch.stack([-0.04 * i + 0.05, 0.06 * i - 0.1, 0.03 * i], dim=1)
    trans = torch.stack([-10.0 + 6.0 * i, 5.0 - 3.0 * i, -90.0 + 15.0 * i], dim=1)
    return pose_from_euler(angles, trans).numpy()


def texture(p: np.ndarray) -> np.ndarray:
    """Smooth RGB (uint8) of world points ``(..., 3)`` (periods of ~60-120 mm)."""
    r = 0.5 + 0.4 * np.sin(p[..., 0] / 19.0 + p[..., 2] / 23.0)
    g = 0.5 + 0.4 * np.sin(p[..., 1] / 17.0 - p[..., 2] / 29.0)
    b = 0.5 + 0.4 * np.cos((p[..., 0] + p[..., 1]) / 21.0)
    return np.rint(255 * np.stack([r, g, b], -1)).astype(np.uint8)


def room_view(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb (H, W, 3) uint8, z-depth (H, W))`` of the room seen from ``T_world_cam``."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1: t is z-depth
    d = rays @ T[:3, :3].T
    o = T[:3, 3]
    with np.errstate(divide="ignore"):
        t = np.where(d != 0, (np.sign(d) * HALF - o) / d, np.inf)  # wall ahead on each axis
    depth = t.min(-1)
    return texture(o + depth[..., None] * d), depth.astype(np.float32)


def box_distance(p: np.ndarray) -> np.ndarray:
    """Distance of world points ``(N, 3)`` to the room's boundary (|box SDF|)."""
    q = np.abs(p) - HALF
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.abs(outside + np.minimum(q.max(1), 0.0))


def rebased(poses: np.ndarray) -> np.ndarray:
    """Poses in the first camera's frame: ``T_0⁻¹ · T_i``."""
    return np.linalg.inv(poses[0]) @ poses


def to_world(points: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Points of the reconstruction (world = first camera) in the room's frame."""
    return points @ T0[:3, :3].T + T0[:3, 3]


def relative_pose_fn(frames: list[np.ndarray], poses: np.ndarray, scale: float = 1.0):
    """A pose_fn returning the true ``T_prev_cur`` of the two frames it is given
    (translation divided by ``scale``), recording the pairs it was called with."""
    calls = []

    def index(rgb):
        return next(k for k, f in enumerate(frames) if np.array_equal(f, rgb))

    def pose_fn(prev, cur):
        a, b = index(prev), index(cur)
        calls.append((a, b))
        T = np.linalg.inv(poses[a]) @ poses[b]
        T[:3, 3] /= scale
        return T

    return pose_fn, calls


@pytest.fixture(scope="module")
def room():
    poses = room_poses(NUM_FRAMES)
    views = [room_view(T) for T in poses]
    return [v[0] for v in views], np.stack([v[1] for v in views]), poses


@pytest.fixture(scope="module")
def gt_run(room, tmp_path_factory):
    frames, depths, poses = room
    out = tmp_path_factory.mktemp("gt")
    result = reconstruct_sequence(frames, K, out, depths=list(depths), poses=poses, **RUN)
    mesh = trimesh.load(result.mesh, process=False)
    return result, mesh


def test_scene_is_consistent(room):
    """The analytic depth back-projects onto the box walls (checks the test scene itself)."""
    frames, depths, poses = room
    for d, T in zip(depths, poses, strict=True):
        pts, _ = depth_to_points(
            torch.from_numpy(d).double(), torch.from_numpy(K), torch.from_numpy(T)
        )
        assert box_distance(pts.numpy()).max() < 1e-4  # float32 depth


def test_gt_mesh_lies_on_the_true_surface(room, gt_run):
    frames, depths, poses = room
    result, mesh = gt_run
    assert isinstance(result, ReconstructionOutputs)
    assert result.num_frames == NUM_FRAMES and result.voxel_size == VOXEL
    assert len(mesh.faces) == result.num_faces > 500
    verts = to_world(np.asarray(mesh.vertices), poses[0])
    # every vertex within two voxels of the true surface (and most much closer)
    dist = box_distance(verts)
    assert dist.max() < 2 * VOXEL
    assert np.median(dist) < 0.5 * VOXEL
    # the observed surface is covered by the mesh
    samples = np.concatenate(
        [
            depth_to_points(
                torch.from_numpy(d).double(), torch.from_numpy(K), torch.from_numpy(T), stride=4
            )[0].numpy()
            for d, T in zip(depths, poses, strict=True)
        ]
    )
    nearest = torch.cdist(torch.from_numpy(samples), torch.from_numpy(verts)).min(1).values
    assert (nearest < 2 * VOXEL).double().mean() > 0.9
    # vertex colours are the texture of the surface there
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64)
    err = np.abs(colors - texture(verts).astype(np.float64))
    assert np.median(err) < 12


def test_output_files(room, gt_run):
    frames, depths, poses = room
    result, mesh = gt_run
    for path in (result.mesh, result.point_cloud, result.trajectory, result.preview):
        assert path.is_file() and path.parent == result.mesh.parent
    assert (result.mesh.name, result.point_cloud.name) == ("mesh.ply", "points.ply")
    assert (result.trajectory.name, result.preview.name) == ("trajectory.txt", "preview.png")
    assert len(mesh.vertices) == result.num_vertices
    # the point cloud: coloured back-projections of every frame, on the true surface
    cloud = trimesh.load(result.point_cloud)
    pts = np.asarray(cloud.vertices)
    assert pts.shape[0] == result.num_points
    assert result.num_points == NUM_FRAMES * H * W  # small scene: no subsampling needed
    assert box_distance(to_world(pts, poses[0])).max() < 1e-3
    cols = np.asarray(cloud.colors)[:, :3]
    assert np.array_equal(cols[: H * W], frames[0].reshape(-1, 3))
    # the preview shows the mesh
    image = np.asarray(Image.open(result.preview))
    assert image.shape == (120, 160, 3)
    assert (image != 255).any(axis=2).mean() > 0.2


def test_trajectory_reads_back_to_the_poses_used(room, gt_run):
    _, _, poses = room
    result, _ = gt_run
    stamps, tum = read_tum(result.trajectory)
    np.testing.assert_allclose(stamps, np.arange(NUM_FRAMES))
    np.testing.assert_allclose(result.poses, rebased(poses), atol=1e-9)
    np.testing.assert_allclose(tum.numpy(), rebased(poses), atol=1e-6)
    np.testing.assert_allclose(tum.numpy()[0], np.eye(4), atol=1e-9)


def test_chained_pose_fn_and_scaled_depth_fn_give_the_same_mesh(room, gt_run, tmp_path):
    """A network pair in another scale (depth and translation / 4), re-scaled with
    depth_scale, fuses to the mesh of the given ground truth."""
    frames, depths, poses = room
    gt_result, gt_mesh = gt_run

    def depth_fn(rgb):
        k = next(k for k, f in enumerate(frames) if np.array_equal(f, rgb))
        return depths[k] / 4.0

    pose_fn, calls = relative_pose_fn(frames, poses, scale=4.0)
    result = reconstruct_sequence(
        iter(frames), K, tmp_path, depth_fn=depth_fn, pose_fn=pose_fn, depth_scale=4.0, **RUN
    )
    assert calls == [(k, k + 1) for k in range(NUM_FRAMES - 1)]
    np.testing.assert_allclose(result.poses, gt_result.poses, atol=1e-9)
    mesh = trimesh.load(result.mesh, process=False)
    assert np.array_equal(mesh.faces, gt_mesh.faces)
    np.testing.assert_allclose(mesh.vertices, gt_mesh.vertices, atol=1e-4)


def test_stride_and_fps(room, tmp_path):
    """stride=2 fuses frames 0, 2, 4; pose_fn sees consecutive kept frames; TUM times are index / fps."""
    frames, depths, poses = room
    pose_fn, calls = relative_pose_fn(frames, poses)
    result = reconstruct_sequence(
        frames, K, tmp_path, depths=depths, pose_fn=pose_fn, stride=2, fps=10.0, **RUN
    )
    assert result.num_frames == 3 and calls == [(0, 2), (2, 4)]
    stamps, tum = read_tum(result.trajectory)
    np.testing.assert_allclose(stamps, [0.0, 0.2, 0.4])
    np.testing.assert_allclose(tum.numpy(), rebased(poses[[0, 2, 4]]), atol=1e-6)
    assert box_distance(to_world(trimesh.load(result.mesh).vertices, poses[0])).max() < 2 * VOXEL


def test_single_frame_max_depth_and_default_voxel(room, tmp_path):
    """One frame needs no pose; depth beyond max_depth is dropped; the default voxel is
    the scene's longest side / resolution."""
    frames, depths, poses = room
    max_depth = 200.0
    result = reconstruct_sequence(
        frames[:1],
        K,
        tmp_path,
        depths=depths[:1],
        max_depth=max_depth,
        resolution=32,
        device="cpu",
        progress=False,
        preview_size=(80, 60),
    )
    kept = np.where(depths[0] <= max_depth, depths[0], 0.0)
    expected, expected_cols = depth_to_points(
        torch.from_numpy(kept).float(),
        torch.from_numpy(K).float(),
        color=torch.from_numpy(frames[0]),
    )
    cloud = trimesh.load(result.point_cloud)
    assert 0 < (kept > 0).sum() < H * W  # the far wall was cut
    np.testing.assert_allclose(np.asarray(cloud.vertices), expected.numpy(), atol=1e-4)
    assert np.array_equal(np.asarray(cloud.colors)[:, :3], expected_cols.numpy())
    extent = float((expected.max(0).values - expected.min(0).values).max())
    assert result.voxel_size == pytest.approx(extent / 32, rel=1e-5)
    verts = np.asarray(trimesh.load(result.mesh).vertices)
    assert verts[:, 2].max() < max_depth + 2 * result.voxel_size
    assert box_distance(to_world(verts, poses[0])).max() < 2 * result.voxel_size
    np.testing.assert_allclose(read_tum(result.trajectory)[1].numpy(), np.eye(4)[None], atol=1e-9)


def test_dense_volume_option_gives_the_sparse_default_mesh(room, gt_run, tmp_path):
    """volume="dense" fuses the same frames on the same lattice into the whole box: the
    default sparse volume's mesh is within 0.1 voxel of it, holding fewer voxels."""
    from depthstream.reconstruction.mesh import vertex_chamfer

    frames, depths, poses = room
    sparse_result, sparse_mesh = gt_run
    dense_result = reconstruct_sequence(
        frames, K, tmp_path, depths=list(depths), poses=poses, volume="dense", **RUN
    )
    dense_mesh = trimesh.load(dense_result.mesh, process=False)
    chamfer, _ = vertex_chamfer(sparse_mesh.vertices, dense_mesh.vertices)
    assert chamfer < 0.1 * VOXEL
    np.testing.assert_allclose(dense_result.bounds[0], sparse_result.bounds[0])
    box = np.prod(np.ceil((dense_result.bounds[1] - dense_result.bounds[0]) / VOXEL) + 1)
    assert dense_result.allocated_voxels == box
    assert 0 < sparse_result.allocated_voxels < dense_result.allocated_voxels


def test_default_voxel_size():
    assert default_voxel_size([0.0, -1.0, 2.0], [2.0, 2.0, 3.0]) == pytest.approx(3.0 / 192)
    assert default_voxel_size(np.zeros(3), np.ones(3), resolution=10) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="no extent"):
        default_voxel_size(np.zeros(3), np.zeros(3))


def test_layout_with_ground_truth_matches_direct_run(room, gt_run, tmp_path):
    """A SCARED tree of the room (written by the synth writer) read back through the layout
    fuses to the same mesh; a frame range with a stride starts the world at its first frame."""
    frames, depths, poses = room
    gt_result, gt_mesh = gt_run
    seq = RenderedSequence(
        scene="endoscopy",
        rgb=np.stack(frames),
        depth=depths,
        rgb_right=None,
        depth_right=None,
        K=K,
        poses=poses,
        baseline=None,
        unit="mm",
        scene_model=None,
    )
    write_scared(tmp_path / "scared", 1, 1, seq)
    layout = open_layout("scared", tmp_path / "scared")
    result = reconstruct_from_layout(
        layout, "dataset1/keyframe1", tmp_path / "out", use_gt_depth=True, use_gt_pose=True, **RUN
    )
    mesh = trimesh.load(result.mesh, process=False)
    assert np.array_equal(mesh.faces, gt_mesh.faces)
    np.testing.assert_allclose(mesh.vertices, gt_mesh.vertices, atol=1e-4)

    part = reconstruct_from_layout(
        layout,
        "dataset1/keyframe1",
        tmp_path / "part",
        use_gt_depth=True,
        use_gt_pose=True,
        frame_range=(1, None),
        stride=2,
        **RUN,
    )
    stamps, tum = read_tum(part.trajectory)
    np.testing.assert_allclose(stamps, [1.0, 3.0])
    np.testing.assert_allclose(tum.numpy(), rebased(poses[[1, 3]]), atol=1e-6)


def _write_video_folder(folder, frames):
    folder.mkdir()
    for k, f in enumerate(frames):
        Image.fromarray(f).save(folder / f"{k:04d}.png")


def test_layout_without_ground_truth_names_root_and_sequence(room, tmp_path):
    frames, depths, _ = room
    folder = tmp_path / "clip"
    _write_video_folder(folder, frames[:2])
    layout = open_layout("video", folder, intrinsics=K)
    with pytest.raises(ValueError, match=r"no ground-truth depth for sequence 'clip'") as err:
        reconstruct_from_layout(
            layout,
            "clip",
            tmp_path / "o",
            use_gt_depth=True,
            use_gt_pose=False,
            pose_fn=lambda a, b: np.eye(4),
            **RUN,
        )
    assert str(folder) in str(err.value)
    with pytest.raises(ValueError, match=r"no ground-truth poses for sequence 'clip'") as err:
        reconstruct_from_layout(
            layout,
            "clip",
            tmp_path / "o",
            use_gt_depth=False,
            use_gt_pose=True,
            depth_fn=lambda rgb: depths[0],
            **RUN,
        )
    assert str(folder) in str(err.value)
    with pytest.raises(ValueError, match=r"sequence 'nope' is not in the dataset"):
        reconstruct_from_layout(layout, "nope", tmp_path / "o", use_gt_depth=True, use_gt_pose=True)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(), r"exactly one of depth_fn .* neither was given"),
        (dict(depths="all", depth_fn=lambda rgb: None), r"exactly one of depth_fn .* not both"),
        (dict(depths=3), r"3 depth maps were given for 5 frames"),
        (dict(depths="all", poses=2), r"2 poses were given for 5 frames"),
        (dict(depths="all"), r"give pose_fn .* or poses .* to fuse 5 frames"),
        (
            dict(depth_fn=lambda rgb: np.ones((H, W + 1)), poses="all"),
            r"depth_fn's depth of frame 0 has shape \(48, 65\)",
        ),
        (
            dict(depths="all", pose_fn=lambda a, b: np.eye(3)),
            r"pose_fn's pose for frame 1 must be a finite \(4, 4\) pose",
        ),
        (
            dict(depths="all", poses="all", max_depth=1.0),
            r"no valid depth in any frame within max_depth",
        ),
        (dict(depths="all", poses="all", voxel_size=0.01), r"voxel_size = 0.01 gives a volume of"),
        (dict(depths="all", poses="all", stride=0), r"stride must be a positive integer"),
        (dict(depths="all", poses="all", volume="octree"), r"volume must be one of sparse, dense"),
    ],
)
def test_bad_input_raises_one_clear_error(room, tmp_path, kwargs, message):
    frames, depths, poses = room
    kwargs = dict(kwargs)
    if "depths" in kwargs:
        kwargs["depths"] = (
            list(depths) if kwargs["depths"] == "all" else list(depths[: kwargs["depths"]])
        )
    if "poses" in kwargs:
        kwargs["poses"] = poses if kwargs["poses"] == "all" else poses[: kwargs["poses"]]
    kwargs.setdefault("device", "cpu")
    kwargs.setdefault("progress", False)
    with pytest.raises(ValueError, match=message):
        reconstruct_sequence(frames, K, tmp_path, **kwargs)
    assert not (tmp_path / "mesh.ply").exists()


def test_bad_frames_and_intrinsics(room, tmp_path):
    frames, depths, poses = room
    with pytest.raises(ValueError, match="the frame sequence is empty"):
        reconstruct_sequence([], K, tmp_path, depths=[], progress=False)
    with pytest.raises(ValueError, match=r"frame 0 must be uint8 RGB"):
        reconstruct_sequence(
            [frames[0].astype(np.float32)], K, tmp_path, depths=depths[:1], progress=False
        )
    with pytest.raises(ValueError, match=r"frame 1 is 48x32, but the first frame is 48x64"):
        reconstruct_sequence(
            [frames[0], frames[1][:, :32]],
            K,
            tmp_path,
            depths=depths[:2],
            poses=poses[:2],
            progress=False,
        )
    with pytest.raises(ValueError, match=r"K must be a finite \(3, 3\)"):
        reconstruct_sequence(
            frames, np.eye(4), tmp_path, depths=depths, poses=poses, progress=False
        )
