"""Shared test settings: small thread counts keep the suite predictable on 2 cores."""

import atexit
import os
import shutil
import tempfile

import pytest
import torch

# compiled inference graphs (depthstream.inference.backends) go to a throw-away cache, not ~/.cache
if "DEPTHSTREAM_CACHE" not in os.environ:
    os.environ["DEPTHSTREAM_CACHE"] = tempfile.mkdtemp(prefix="depthstream-test-cache-")
    atexit.register(shutil.rmtree, os.environ["DEPTHSTREAM_CACHE"], ignore_errors=True)

# tests use tiny tensors: one thread is fastest for them, and keeps runs comparable
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# ----------------------------------------------------------------------------- shared synthetic data
# Rendered once per session and shared by the tests that train configs (tests/test_configs_train.py,
# tests/test_seeding.py): keep them tiny, never write into them.


def _without_ground_truth(src, dst, patterns):
    """A copy of the tree ``src`` at ``dst`` without the files matching ``patterns`` (GT depth)."""
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(*patterns))
    return dst


@pytest.fixture(scope="session")
def synth_kitti(tmp_path_factory):
    """KITTI raw tree: 3 drives (train / val / test) of 6 frames at 96x192 with stereo and proj_depth
    ground truth (no LiDAR scans: simulating them costs a minute on 2 cores)."""
    from depthstream.data.synth import synthesize

    root = tmp_path_factory.mktemp("synth_kitti") / "kitti"
    return synthesize("driving", root, sequences=3, frames=6, height=96, width=192, seed=0, progress=False, velodyne=False)


@pytest.fixture(scope="session")
def synth_kitti_no_gt(synth_kitti, tmp_path_factory):
    """The same drives without ground-truth depth (no proj_depth)."""
    return _without_ground_truth(synth_kitti, tmp_path_factory.mktemp("synth_kitti_no_gt") / "kitti",
                                 ["velodyne_points", "proj_depth"])


@pytest.fixture(scope="session")
def synth_scared(tmp_path_factory):
    """SCARED tree: 3 keyframes of 6 frames at 64x80 with ground truth and poses."""
    from depthstream.data.synth import synthesize

    root = tmp_path_factory.mktemp("synth_scared") / "scared"
    return synthesize("endoscopy", root, sequences=3, frames=6, height=64, width=80, seed=0, progress=False)


@pytest.fixture(scope="session")
def synth_scared_no_gt(synth_scared, tmp_path_factory):
    """The SCARED tree without its groundtruth/ folders (how SCARED's training keyframes come)."""
    return _without_ground_truth(synth_scared, tmp_path_factory.mktemp("synth_scared_no_gt") / "scared",
                                 ["groundtruth"])
