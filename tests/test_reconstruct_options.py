"""reconstruct_sequence's settings as one ReconstructionOptions object: the same files as the
keyword settings, keywords override the object, one sentence per bad setting; and its parts
(read_frames, camera_poses, volume_box) on a small rendered endoscopy sequence."""

import dataclasses

import numpy as np
import pytest
import torch

from depthstream.data.synth.renderer import render_sequence
from depthstream.reconstruction.pipeline import (
    ReconstructionOptions,
    camera_poses,
    default_voxel_size,
    read_frames,
    reconstruct_sequence,
    volume_box,
)
from depthstream.reconstruction.tsdf import bounds_from_frames


@pytest.fixture(scope="module")
def clip():
    return render_sequence("endoscopy", 4, 24, 32, seed=2)


SMALL = dict(device="cpu", progress=False, preview_size=(40, 30), resolution=24)


def _files(result):
    return [p.read_bytes() for p in (result.mesh, result.point_cloud, result.trajectory)]


def test_options_object_writes_what_the_keyword_settings_write(clip, tmp_path):
    frames, depths = list(clip.rgb), list(clip.depth)
    by_keyword = reconstruct_sequence(
        frames, clip.K, tmp_path / "kw", depths=depths, poses=clip.poses, stride=2, **SMALL
    )
    options = ReconstructionOptions(stride=2, **SMALL)
    by_object = reconstruct_sequence(
        frames, clip.K, tmp_path / "obj", depths=depths, poses=clip.poses, options=options
    )
    assert by_object.num_frames == by_keyword.num_frames == 2
    assert _files(by_object) == _files(by_keyword)
    # a keyword setting overrides the object's field; the object itself is left as it was
    overridden = reconstruct_sequence(
        frames, clip.K, tmp_path / "ov", depths=depths, poses=clip.poses, options=options, stride=1
    )
    assert overridden.num_frames == 4 and options.stride == 2


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("stride", 0, "stride must be a positive integer"),
        ("depth_scale", float("nan"), "depth_scale must be a positive number"),
        ("max_depth", -1.0, "max_depth must be positive"),
        ("voxel_size", 0.0, "voxel_size must be a positive number"),
        ("fps", 0.0, "fps must be positive"),
        ("volume", "octree", "volume must be one of sparse, dense"),
    ],
)
def test_each_bad_setting_gets_one_sentence(field, value, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(ReconstructionOptions(), **{field: value}).check()


def test_unknown_setting_is_refused(clip, tmp_path):
    with pytest.raises(TypeError, match="voxel"):
        reconstruct_sequence(list(clip.rgb), clip.K, tmp_path, depths=list(clip.depth), voxels=1.0)


def test_parts_keep_frames_rebase_poses_and_grow_the_box(clip):
    opts = ReconstructionOptions(stride=2, max_depth=60.0, fps=5.0, resolution=20, progress=False)
    kept = read_frames(iter(clip.rgb), opts, depths=list(clip.depth))
    assert kept.index == [0, 2] and kept.num_input == 4
    assert all(d.max() <= 60.0 for d in kept.depth) and (kept.depth[0] == 0).any()
    T, stamps = camera_poses(kept, clip.poses, None, opts.fps)
    np.testing.assert_allclose(stamps, [0.0, 0.4])
    torch.testing.assert_close(T[0], torch.eye(4, dtype=torch.float64))
    expected = np.linalg.inv(clip.poses[0]) @ clip.poses[2]  # world = the first kept camera
    np.testing.assert_allclose(T[1].numpy(), expected, atol=1e-9)
    depths = [torch.from_numpy(d) for d in kept.depth]
    box = volume_box(depths, torch.from_numpy(clip.K), T, opts)
    lower, upper = bounds_from_frames(depths, [torch.from_numpy(clip.K)] * 2, list(T), stride=1)
    assert box.voxel == default_voxel_size(lower, upper, 20) and box.trunc == 4.0 * box.voxel
    torch.testing.assert_close(box.lower, lower - 5.0 * box.voxel)
    torch.testing.assert_close(box.upper, upper + 5.0 * box.voxel)
