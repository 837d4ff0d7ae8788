"""The endoscope's rotation (issue 17): the renderer option ``rotation_scale``, the warp's
rotation convention against the renderer's, and the pose evaluation's use of the rotation."""

from __future__ import annotations

import hashlib
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from depthstream.data.synth.endoscopy import EndoscopyScene
from depthstream.data.synth.scenes import build_scene
from depthstream.evaluation.trajectory import relative_poses, rotation_error, snippet_ate

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("endo_pose_probe", ROOT / "benchmarks" / "endo_pose_probe.py")
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)

#: sha256 of ``EndoscopyScene(seed, 12)._poses`` rounded to 1e-6 (``_rounded``), computed with
#: the renderer before ``rotation_scale`` existed. Rounded, because numpy's sin / cos kernels
#: differ in the last bits between AVX2 and AVX-512 machines; a rendered image's bits differ
#: more, so the render is compared with itself at ``rotation_scale=1`` on the same machine.
POSES_SHA = {
    0: "eff1a5923cbf1f1ab4888da188196f3c02784e58579efe197ee4ca1316a63f59",
    5: "8e06ca8eda8b3d43610137db9c956d08fe6235894ed71a1ab0f195df8b986020",
}


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _rounded(poses: np.ndarray) -> np.ndarray:
    return np.round(poses, 6) + 0.0  # + 0.0 turns -0.0 into 0.0


def _per_frame_angle(scene: EndoscopyScene) -> np.ndarray:
    rel = relative_poses(torch.from_numpy(scene._poses))
    return probe.rotation_vector(rel[:, :3, :3]).norm(dim=1).numpy()


@pytest.mark.parametrize("seed", sorted(POSES_SHA))
def test_default_rotation_scale_is_the_original_renderer_bit_for_bit(seed):
    default = EndoscopyScene(seed, 12)._poses
    assert _sha(_rounded(default)) == POSES_SHA[seed]
    np.testing.assert_array_equal(EndoscopyScene(seed, 12, rotation_scale=1.0)._poses, default)


def test_default_render_is_rotation_scale_one_bit_for_bit():
    default = EndoscopyScene(5, 4).render(2, height=24, width=32)
    explicit = EndoscopyScene(5, 4, rotation_scale=1.0).render(2, height=24, width=32)
    for key in ("rgb", "depth"):
        np.testing.assert_array_equal(default[key].numpy(), explicit[key].numpy())
    assert not np.array_equal(  # and the option reaches the render
        EndoscopyScene(5, 4, rotation_scale=0.25).render(2, height=24, width=32)["rgb"].numpy(),
        default["rgb"].numpy(),
    )


@pytest.mark.parametrize("seed", [0, 3, 4])
def test_rotation_scale_turns_less_on_the_same_path(seed):
    full, low = EndoscopyScene(seed, 16), EndoscopyScene(seed, 16, rotation_scale=0.25)
    np.testing.assert_array_equal(full._poses[:, :3, 3], low._poses[:, :3, 3])  # same positions
    assert _per_frame_angle(low).mean() < 0.6 * _per_frame_angle(full).mean()


def test_rotation_scale_bad_values_and_scene():
    with pytest.raises(ValueError, match="rotation_scale"):
        EndoscopyScene(0, 4, rotation_scale=-0.5)
    with pytest.raises(ValueError, match="endoscopy scene only"):
        build_scene("driving", 0, 4, rotation_scale=0.5)


@pytest.fixture(scope="module")
def pairs():
    seq = probe.render_sequence(0, 6, 32, 48, rotation_scale=0.25)
    return probe.pairs_of(seq, [1, 2, 3, 4])


def test_warp_with_the_renderers_rotation_beats_its_inverse_and_none(pairs):
    """The oracle: the renderer's T_source_target in the warp's convention synthesises the
    target better than the same motion with its rotation transposed, or removed."""
    true = pairs["true"]
    flipped, none = true.clone(), true.clone()
    flipped[:, :3, :3] = true[:, :3, :3].transpose(1, 2)
    none[:, :3, :3] = torch.eye(3)
    e_true = float(probe.photometric_loss(pairs, true))
    assert e_true < 0.7 * float(probe.photometric_loss(pairs, flipped))
    assert e_true < 0.7 * float(probe.photometric_loss(pairs, none))


def test_photometric_objective_recovers_the_rotation_with_true_depth(pairs, capsys):
    """A free pose per pair, from the identity, learns the renderer's rotation (residual well
    below the identity's) and its translation direction."""
    torch.manual_seed(0)
    out = probe.free_probe(pairs, steps=200, lr=4e-3)
    assert out["residual_deg"] < 0.45 * out["identity_deg"]
    assert out["t_cos"] > 0.95


def test_pose_evaluation_scores_the_predicted_rotation():
    """The snippet RE is 0 for the true relative poses, the identity's for no rotation, and
    between for half the rotation: a prediction's rotation reaches the metric."""
    gt = torch.from_numpy(EndoscopyScene(0, 10)._poses)
    rel = relative_poses(gt)
    eye = torch.eye(4, dtype=rel.dtype).expand_as(rel).clone()
    eye[:, :3, 3] = rel[:, :3, 3]
    half = rel.clone()
    rv = probe.rotation_vector(rel[:, :3, :3].float()).double() / 2
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    half[:, :3, :3] = axis_angle_to_rotation_matrix(rv)
    re_true, re_none, re_half = (rotation_error(gt, r)[0] for r in (rel, eye, half))
    assert re_true < 1e-9 and snippet_ate(gt, rel)[0] < 1e-9
    assert 0.3 * re_none < re_half < 0.7 * re_none
    assert re_none > math.radians(3)


def test_render_sequence_passes_rotation_scale_to_the_scene():
    from depthstream.data.synth.renderer import render_sequence

    seq = render_sequence("endoscopy", 3, 16, 16, seed=4, rotation_scale=0.25)
    np.testing.assert_array_equal(seq.poses, EndoscopyScene(4, 3, rotation_scale=0.25)._poses)


@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "--out", "/tmp/x", "--rotation-scale", "0.5"],
        ["synth", "--out", "/tmp/x", "--scene", "endoscopy", "--rotation-scale", "-1"],
    ],
)
def test_bad_rotation_scale_is_one_sentence(argv, capsys):
    from depthstream.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--rotation-scale" in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
