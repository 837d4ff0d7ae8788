"""The stereo method end to end: objective, checkpoint calibration, predictor, evaluation, configs.

The scenes are hand-made so that the true disparity is known exactly: every image row lies
at one depth ``Z(y)`` (far at the top, 3 m at the bottom), the left view is a smooth analytic
texture that fades to black near the left and right sides, and the right view is the same
texture sampled at ``x + d(y)`` with ``d = fx · B / Z``. Reconstructing a view from the
other with the true disparity then only meets bilinear-interpolation error (out-of-image
reads hit the black sides, which is also what zero padding returns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from depthstream.config import ConfigError, load_config
from depthstream.core.checkpoint import load_checkpoint
from depthstream.data.formats import open_layout
from depthstream.data.sequences import FrameDataset, entries_for_sequences
from depthstream.data.synth.writers import write_kitti_raw, write_kitti_stereo2015
from depthstream.evaluation.stereo import (
    evaluate_dense,
    evaluate_kitti_stereo2015,
    flip_post_processed,
)
from depthstream.geometry.postprocess import post_process_disparity
from depthstream.inference.predictor import DepthPredictor
from depthstream.models.depth_net import build_depth_net
from depthstream.models.stereo_output import STEREO_OUTPUT, stereo_checkpoint_info
from depthstream.training.stereo import StereoObjective
from depthstream.training.trainer import lr_factor

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "stereo"
BASELINE = 0.54
SCALE = 0.3  # monodepth's disparity = 0.3 sigmoid


# ----------------------------------------------------------------------------- scenes


def row_depths(h: int) -> np.ndarray:
    """``(h,)`` depth of each row in metres: 20 m at the top down to 3 m at the bottom."""
    return np.linspace(20.0, 3.0, h)


def texture(y: np.ndarray, x: np.ndarray, width: int, margin: float) -> np.ndarray:
    """``(..., 3)`` smooth colours in [0, 1], zero within ``margin`` px of either side."""
    ramp = np.clip(np.minimum(x - margin, width - 1 - margin - x) / 6.0, 0.0, 1.0)
    window = 0.5 - 0.5 * np.cos(np.pi * ramp)
    channels = [
        0.5 + 0.22 * np.sin(0.11 * x + 0.05 * y + c) + 0.18 * np.cos(0.06 * x - 0.07 * y + 2 * c)
        for c in range(3)
    ]
    return np.stack(channels, -1) * window[..., None]


def stereo_pair(
    h: int, w: int, fx: float, plane: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(left (h, w, 3), right (h, w, 3), depth (h, w))`` float64 images of the row scene
    (or of a fronto-parallel plane at depth ``plane``)."""
    rows = row_depths(h) if plane is None else np.full(h, float(plane))
    depth = np.repeat(rows[:, None], w, axis=1)
    d = fx * BASELINE / depth  # left u matches right u - d
    margin = math.ceil(d.max()) + 2.0
    y, x = np.meshgrid(
        np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij"
    )
    return texture(y, x, w, margin), texture(y, x + d, w, margin), depth


def stereo_batch(left: np.ndarray, right: np.ndarray, fx: float) -> dict[str, torch.Tensor]:
    """A one-sample stereo batch of a :func:`stereo_pair` of a 32 x 96 image: the two views
    ``(1, 3, h, w)`` float32, ``K`` with the principal point (47.5, 15.5) and the baseline."""
    to_t = lambda a: torch.from_numpy(a).float().permute(2, 0, 1)[None]  # noqa: E731
    return {
        "image": to_t(left),
        "image_right": to_t(right),
        "K": torch.tensor([[fx, 0, 47.5], [0, fx, 15.5], [0, 0, 1.0]])[None],
        "baseline": torch.tensor([BASELINE]),
    }


@dataclass
class Rendered:
    """The fields of the renderer's ``RenderedSequence`` that the writers read."""

    rgb: np.ndarray
    depth: np.ndarray
    rgb_right: np.ndarray
    depth_right: np.ndarray
    K: np.ndarray
    poses: np.ndarray
    baseline: float
    scene: str = "driving"
    unit: str = "m"
    scene_model: object = None


def rendered(h: int, w: int, fx: float, frames: int = 2) -> Rendered:
    left, right, depth = stereo_pair(h, w, fx)
    rgb = np.repeat((left * 255 + 0.5).astype(np.uint8)[None], frames, 0)
    rgb_right = np.repeat((right * 255 + 0.5).astype(np.uint8)[None], frames, 0)
    d = np.repeat(depth.astype(np.float32)[None], frames, 0)
    K = np.array([[fx, 0.0, (w - 1) / 2], [0.0, fx, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return Rendered(rgb, d, rgb_right, d.copy(), K, np.repeat(np.eye(4)[None], frames, 0), BASELINE)


def true_sigmoids(
    disp_fraction: torch.Tensor, num_scales: int = 4, right: torch.Tensor | None = None
) -> list[torch.Tensor]:
    """Per-scale ``(B, 2, h, w)`` sigmoids whose left (and right, default the same) disparities
    are ``disp_fraction`` ``(B, 1, H, W)`` (``right``)."""
    right = disp_fraction if right is None else right
    full = torch.cat([disp_fraction, right], 1) / SCALE
    h, w = full.shape[-2:]
    return [
        full if s == 0 else F.interpolate(full, size=(h >> s, w >> s), mode="area")
        for s in range(num_scales)
    ]


class FixedDisparityNet(nn.Module):
    """Returns given sigmoid maps, whatever the image (a network that predicts the true disparity)."""

    def __init__(self, sigmoids: list[torch.Tensor]):
        super().__init__()
        self.sigmoids = sigmoids
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, image, state=None):
        return {"disp": [s + 0 * self.dummy for s in self.sigmoids], "depth": None, "state": None}


def stereo_cfg(**overrides):
    args = [f"{k}={v}" for k, v in overrides.items()]
    return load_config(CONFIGS / "_base.yaml", args)


# ----------------------------------------------------------------------------- the objective


def test_true_disparity_gives_near_zero_appearance_loss_and_a_wrong_one_does_not():
    # a plane 8 px of disparity away: a whole-pixel shift at all four scales (8, 4, 2, 1 px),
    # so the area-downsampled views stay exact shifts of each other
    h, w, fx = 32, 96, 0.58 * 96
    left, right, depth = stereo_pair(h, w, fx, plane=fx * BASELINE / 8)
    batch = {
        **stereo_batch(left, right, fx),
        # Godard computes the loss on the augmented pair: un-augmented copies must be ignored
        "image_raw": torch.zeros(1, 3, h, w),
        "image_right_raw": torch.ones(1, 3, h, w),
    }
    truth = torch.from_numpy(fx * BASELINE / depth / w).float()[None, None]
    # monodepth's zero padding: the scene's black sides are what out-of-image reads return
    objective = StereoObjective(stereo_cfg(), padding_mode="zeros").eval()
    losses, outputs = objective(FixedDisparityNet(true_sigmoids(truth)), batch)
    assert losses["appearance"] < 1e-3  # 4 scales x 2 views of 0.85 (1-SSIM)/2 + 0.15 L1
    # d_l = d_r = 1/12 of the width everywhere: the maps agree except in the 1/12 of the columns
    # whose match lies outside the image (zero padding reads 0 there): 1/144 per view and scale
    assert losses["lr_consistency"].item() == pytest.approx(8 / 144, rel=1e-3)
    for wrong in (0.5 * truth, 1.6 * truth):
        wrong_losses, _ = objective(FixedDisparityNet(true_sigmoids(wrong)), batch)
        assert wrong_losses["appearance"] > 5 * losses["appearance"]
    # eq. 1 with monodepth's weights 1, 0.1, 1
    expected = losses["appearance"] + 0.1 * losses["smoothness"] + losses["lr_consistency"]
    torch.testing.assert_close(losses["loss"], expected)
    torch.testing.assert_close(outputs["disp"][0][:, :1], truth)


def write_raw_tree(root: Path, h: int, w: int, fx: float, drives: int = 1, frames: int = 2) -> Path:
    for drive in range(1, drives + 1):
        write_kitti_raw(root, "2011_09_26", drive, rendered(h, w, fx, frames))
    return root


def test_metric_depth_from_the_true_disparity_equals_the_ground_truth(tmp_path):
    # native 64x192, trained at 32x96: the objective must use the batch's (rescaled) K and width
    fx_native = 0.58 * 192
    layout = open_layout(
        "kitti_raw", write_raw_tree(tmp_path, 64, 192, fx_native), depth_source="dense"
    )
    data = FrameDataset(
        layout, entries_for_sequences(layout, layout.sequences()), 32, 96, stereo=True
    )
    batch = torch.utils.data.default_collate([data[0], data[1]])
    gt = batch["depth"]
    assert batch["K"][0, 0, 0] == pytest.approx(fx_native / 2)  # the intrinsics follow the resize
    truth = fx_native * BASELINE / (gt * 192)  # a width fraction is the same at every resolution
    net = FixedDisparityNet(true_sigmoids(truth, right=0.5 * truth))  # depth is the left view's
    _, outputs = StereoObjective(stereo_cfg()).eval()(net, batch)
    torch.testing.assert_close(outputs["depth"], gt, rtol=1e-5, atol=0)
    assert outputs["gt"] is batch["depth"]


class TinyStereoNet(nn.Module):
    """A few convolutions; sigmoid maps at 4 scales by average pooling the full-resolution logits."""

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 16, 3, padding=1),
            nn.ELU(),
            nn.Conv2d(16, 16, 3, padding=2, dilation=2),
            nn.ELU(),
            nn.Conv2d(16, 2, 3, padding=1),
        )

    def forward(self, image, state=None):
        logits = self.net(image) - 2.0
        return {
            "disp": [torch.sigmoid(F.avg_pool2d(logits, 2**s) if s else logits) for s in range(4)]
        }


def test_loss_falls_when_a_tiny_model_overfits_one_stereo_batch():
    h, w, fx = 32, 96, 0.58 * 96
    left, right, _ = stereo_pair(h, w, fx)
    batch = stereo_batch(left, right, fx)
    torch.manual_seed(0)
    model, objective = TinyStereoNet(), StereoObjective(stereo_cfg())
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    for _ in range(60):
        losses, _ = objective(model, batch)
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
        history.append(float(losses["loss"].detach()))
    assert history[-1] < 0.6 * history[0]
    assert objective.fx_over_width.item() == pytest.approx(0.58)  # recorded while training
    assert objective.baseline.item() == pytest.approx(BASELINE)


@pytest.mark.parametrize(
    "override, field",
    [
        ({"data.stereo": "false"}, "data.stereo"),
        ({"model.decoder_args.num_output_channels": 1}, "model.decoder_args.num_output_channels"),
        ({"data.sequence_length": 3}, "data.sequence_length"),
        ({"objective.disparity_scale": 0}, "objective.disparity_scale"),
    ],
)
def test_objective_rejects_configs_it_cannot_train(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        StereoObjective(stereo_cfg(**override))


# ----------------------------------------------------------------------------- training + predictor


def test_training_stores_the_calibration_and_the_checkpoint_predicts_metric_depth(tmp_path):
    from depthstream.training.run import train_experiment

    h, w, fx = 64, 128, 0.58 * 128
    root = write_raw_tree(tmp_path / "data", h, w, fx, drives=3, frames=4)
    from depthstream.data.synth.writers import holdout_splits, write_split_files

    layout = open_layout("kitti_raw", root, depth_source="dense")
    write_split_files(root / "splits", holdout_splits(layout.sequences(), [4, 4, 4]))
    cfg = stereo_cfg(
        **{
            "data.root": root,
            "data.height": h,
            "data.width": w,
            "data.depth_source": "proj_depth",
            "data.num_workers": 0,
            "model.encoder": "resnet18",
            "model.encoder_args.output_stride": 32,
            "model.decoder_args.channels": "[8, 8, 16, 16, 32]",
            "train.epochs": 1,
            "train.batch_size": 2,
            "train.device": "cpu",
            "train.progress": "false",
            "train.out_dir": tmp_path / "run",
        }
    )
    run = train_experiment(cfg)
    ckpt = load_checkpoint(run / "best.pt")
    info = stereo_checkpoint_info(ckpt)
    assert info["fx_over_width"] == pytest.approx(0.58) and info["baseline"] == pytest.approx(
        BASELINE
    )
    assert info["disparity_scale"] == SCALE
    predictor = DepthPredictor.from_checkpoint(run / "best.pt", device="cpu", precision="fp32")
    assert predictor.output == STEREO_OUTPUT
    image = layout.image(layout.sequences()[0], 0)
    disp = predictor.predict_disparity(image)
    depth = predictor.predict(image)
    np.testing.assert_allclose(depth, 0.58 * BASELINE / disp, rtol=1e-5)
    # the caller's calibration wins: twice the focal length, twice the depth
    np.testing.assert_allclose(
        predictor.predict(image, fx=2 * fx, baseline=BASELINE), 2 * depth, rtol=1e-5
    )
    # a depth network's checkpoint is not a stereo one
    assert stereo_checkpoint_info({"config": {"objective": {"name": "supervised"}}}) is None


class _Pointwise(nn.Module):
    """A per-pixel "network": each pixel's mean colour plus ``ramp`` times its column in [0, 1]."""

    def __init__(self, ramp: float = 0.0):
        super().__init__()
        self.ramp = ramp
        self.dummy = nn.Parameter(torch.zeros(()))

    def _ramp(self, image):
        w = image.shape[-1]
        return self.ramp * torch.linspace(0, 1, w, device=image.device).view(1, 1, 1, w) + 0 * self.dummy


class PointwiseNet(_Pointwise):
    """Disparity sigmoid from each pixel's own colour (plus an optional column ramp), at 4 scales."""

    def forward(self, image, state=None):
        sig = torch.sigmoid(4 * image.mean(1, keepdim=True) - 2 + self._ramp(image))
        sig = sig.expand(-1, 2, -1, -1)
        return {
            "disp": [F.avg_pool2d(sig, 2**s) if s else sig for s in range(4)],
            "depth": None,
            "state": None,
        }


class PointwiseDepthNet(_Pointwise):
    """A depth network: depth from each pixel's own colour plus an optional column ramp."""

    def forward(self, image, state=None):
        inverse = 0.1 + image.mean(1, keepdim=True) + self._ramp(image)
        return {"disp": None, "depth": 1.0 / inverse, "state": None}


def stereo_predictor(net: nn.Module, size=(32, 64), post_process=False) -> DepthPredictor:
    return DepthPredictor(
        net,
        size,
        device="cpu",
        precision="fp32",
        output=STEREO_OUTPUT,
        fx_over_width=0.58,
        baseline=BASELINE,
        post_process=post_process,
    )


def test_post_processing_a_symmetric_input_changes_nothing():
    half = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    image = np.concatenate([half, half[:, ::-1]], axis=1)  # mirror-symmetric, 32 x 64
    plain = stereo_predictor(PointwiseNet())
    flipped = stereo_predictor(PointwiseNet(), post_process=True)
    np.testing.assert_allclose(
        flipped.predict_disparity(image), plain.predict_disparity(image), atol=1e-7
    )
    np.testing.assert_allclose(flipped.predict(image), plain.predict(image), rtol=1e-6)
    # a network that is not flip-equivariant: post-processing is monodepth's blend of the two passes
    ramp = stereo_predictor(PointwiseNet(ramp=3.0))
    direct = torch.from_numpy(ramp.predict_disparity(image))
    of_flipped = torch.from_numpy(ramp.predict_disparity(np.ascontiguousarray(image[:, ::-1])))
    blended = ramp.predict_disparity(image, post_process=True)
    np.testing.assert_allclose(
        blended, post_process_disparity(direct[None, None], of_flipped[None, None])[0, 0], atol=1e-6
    )
    assert np.abs(blended - direct.numpy()).max() > 0.01
    # a depth network: its inverse depth is post-processed the same way
    for net in (PointwiseDepthNet(), PointwiseDepthNet(ramp=2.0)):
        plain_depth = DepthPredictor(net, (32, 64), "cpu", "fp32")
        inverse = torch.from_numpy(1 / plain_depth.predict(image))
        inverse_of_flipped = torch.from_numpy(
            1 / plain_depth.predict(np.ascontiguousarray(image[:, ::-1]))
        )
        expected = (
            1 / post_process_disparity(inverse[None, None], inverse_of_flipped[None, None])[0, 0]
        )
        processed = DepthPredictor(net, (32, 64), "cpu", "fp32", post_process=True).predict(image)
        np.testing.assert_allclose(processed, expected, rtol=1e-5)
        if net.ramp == 0:  # flip-equivariant network, symmetric image: nothing changes
            np.testing.assert_allclose(processed, plain_depth.predict(image), rtol=1e-6)
        else:
            assert np.abs(processed - plain_depth.predict(image)).max() > 0.01
    with pytest.raises(ValueError, match="no calibration"):
        DepthPredictor(
            PointwiseNet(), (32, 64), device="cpu", precision="fp32", output=STEREO_OUTPUT
        ).predict(image)


# ----------------------------------------------------------------------------- evaluation


def test_flip_post_processing_of_a_plain_disparity_function():
    image = np.random.default_rng(1).integers(0, 256, (8, 40, 3), dtype=np.uint8)
    columns = np.linspace(0, 1, 40, dtype=np.float32)
    equivariant = lambda im: im.mean(-1).astype(np.float32) / 2550  # noqa: E731
    ramped = lambda im: equivariant(im) + 0.05 * columns  # noqa: E731
    np.testing.assert_allclose(
        flip_post_processed(equivariant)(image), equivariant(image), rtol=1e-6
    )
    d, d_f = (torch.from_numpy(ramped(x))[None, None] for x in (image, image[:, ::-1]))
    np.testing.assert_allclose(
        flip_post_processed(ramped)(image), post_process_disparity(d, d_f)[0, 0], rtol=1e-6
    )


def perfect_callable(layout, w: int):
    """image -> the true disparity (fraction of the width) of the tree's image that it is."""
    truth = {}
    for seq in layout.sequences():
        disparity = layout.disparity_map(seq) if hasattr(layout, "disparity_map") else None
        if disparity is None:  # KITTI raw: from the dense depth and the rig
            depth = layout.depth(seq, 0)
            fx, base = layout.intrinsics(seq)[0, 0], layout.stereo(seq).baseline
            disparity = np.where(depth > 0, fx * base / np.maximum(depth, 1e-6), 0)
        truth[layout.image(seq, 0).tobytes()] = np.maximum(disparity, 1e-3) / w
    return lambda image: truth[image.tobytes()]


def test_a_perfect_prediction_scores_zero_on_a_kitti_2015_tree_with_two_calibrations(tmp_path):
    h, w = 32, 96
    for image_id, fx in enumerate((0.58 * w, 0.81 * w)):  # each image has its own calibration file
        seq = rendered(h, w, fx)
        seq.rgb[:] = np.roll(seq.rgb, 5 * image_id, axis=0)  # distinct images
        write_kitti_stereo2015(tmp_path, image_id, seq, frame=0)
    layout = open_layout("kitti_stereo2015", tmp_path)
    report = evaluate_kitti_stereo2015(perfect_callable(layout, w), tmp_path)
    metrics = report.accumulator.mean()
    assert len(report.accumulator) == 2 and report.skipped == 0
    assert metrics["abs_rel"] < 1e-5 and metrics["rmse"] < 1e-3 and metrics["a1"] == 1.0
    # both images score ~0 although their focal lengths differ: each used its own calibration
    # (one focal length for both would give abs_rel 0.5 (1 - 0.58 / 0.81) = 0.14)
    fxs = [layout.intrinsics(seq)[0, 0] for seq in layout.sequences()]
    assert fxs == pytest.approx([0.58 * w, 0.81 * w])


def test_dense_evaluation_with_a_stereo_predictor(tmp_path):
    h, w, fx = 32, 96, 0.58 * 96
    root = write_raw_tree(tmp_path, h, w, fx)
    (root / "splits").mkdir()
    (root / "splits" / "test_files.txt").write_text("2011_09_26/2011_09_26_drive_0001_sync 0 l\n")
    layout = open_layout("kitti_raw", root, depth_source="dense")
    report = evaluate_dense(perfect_callable(layout, w), root)
    assert report.accumulator.mean()["abs_rel"] < 1e-5
    # the same through a DepthPredictor whose network outputs the true disparity's sigmoid
    truth = torch.from_numpy(
        perfect_callable(layout, w)(layout.image(layout.sequences()[0], 0))
    ).float()
    predictor = stereo_predictor(FixedDisparityNet(true_sigmoids(truth[None, None])), size=(h, w))
    assert evaluate_dense(predictor, root).accumulator.mean()["abs_rel"] < 1e-4


# ----------------------------------------------------------------------------- configs

ROW_FILES = sorted(p for p in CONFIGS.glob("*.yaml") if not p.name.startswith("_"))
# the paper's parameter counts (millions): Tables 1, 2, D.1-D.5
PAPER_PARAMS = {
    "t1": 58.4,
    "d1": 58.4,
    "d2": 58.4,
    "d5": 58.4,
    "d4": 60.7,
    "t2_godard_os64": 58.4,
    "t2_godard_os16": 58.4,
    "t2_ours_a": 58.4,
    "t2_ours_b": 44.1,
    **{
        f"d3_os32_aspp_{'-'.join(['1'] * n)}": p
        for n, p in zip(range(1, 8), (44.1, 48.9, 53.6, 58.4, 63.3, 68.0, 72.8))
    },
}


def paper_params(stem: str) -> float:
    return PAPER_PARAMS.get(stem, PAPER_PARAMS.get(stem[:2]))


def test_every_row_of_every_table_has_a_config_naming_it():
    counts = {}
    for path in ROW_FILES:
        counts[path.stem[:2]] = counts.get(path.stem[:2], 0) + 1
        table = {"t": "Table ", "d": "Table D."}[path.stem[0]] + path.stem[1]
        assert path.read_text().startswith(f"# {table}, row "), path.name
    assert counts == {"t1": 4, "t2": 4, "d1": 4, "d2": 6, "d3": 7, "d4": 2, "d5": 4}


@pytest.mark.parametrize("path", ROW_FILES, ids=lambda p: p.stem)
def test_config_loads_and_builds_with_its_rows_parameter_count(path):
    cfg = load_config(path)
    assert (
        cfg.objective.name == "stereo"
        and cfg.data.stereo
        and (cfg.data.height, cfg.data.width) == (256, 512)
    )
    with torch.device("meta"):
        model = build_depth_net(cfg.model)
    count = sum(p.numel() for p in model.parameters())
    expected = paper_params(path.stem) * 1e6  # at every output stride, 64 included
    assert abs(count - expected) < 0.1e6, (count, expected)
    StereoObjective(cfg)  # the objective accepts every row


def test_configs_follow_the_papers_schedule_and_lr_rule():
    for path in ROW_FILES:
        cfg = load_config(path)
        o = cfg.optim
        assert o.lr == pytest.approx(1e-4 * cfg.train.batch_size / 8)  # 2e-4 at batch 16
        assert (o.betas, o.eps, cfg.train.epochs) == ([0.9, 0.999], 1e-8, 50)
        factors = [lr_factor(e, o) for e in (0, 29, 30, 39, 40, 49)]
        assert factors == [
            1.0,
            1.0,
            0.5,
            0.5,
            0.25,
            0.25,
        ]  # constant 30 epochs, then halved every 10
        a = cfg.data.augment
        assert (a.gamma, a.brightness_scale, a.color_shift) == ([0.8, 1.2], [0.5, 2.0], [0.8, 1.2])
        assert a.jitter_prob == 0 and a.flip_prob == 0.5
        assert (
            cfg.objective.appearance_weight,
            cfg.objective.smoothness_weight,
            cfg.objective.lr_consistency_weight,
        ) == (1, 0.1, 1)


def test_cpu_recipe_keeps_the_papers_loss_and_augmentation_and_the_schedules_shape():
    # configs/stereo_recipe.yaml (issue 17's CPU recipe, docs/stereo.md) is a named lighter
    # variant: only the encoder, the resolution, the batch, the lr and the epoch count may differ
    # from _base.yaml; the schedule keeps monodepth's shape (constant for 60 % of the epochs,
    # then halved every 20 %, as 30 / 10 of 50 epochs)
    base = load_config(CONFIGS / "_base.yaml")
    cfg = load_config(CONFIGS.parent / "stereo_recipe.yaml")
    assert cfg.objective == base.objective and cfg.data.augment == base.data.augment
    assert (cfg.model.encoder, cfg.model.num_scales) == ("resnet18", 4)
    assert cfg.model.decoder_args["num_output_channels"] == 2 and cfg.data.stereo
    o, epochs = cfg.optim, cfg.train.epochs
    assert (o.schedule, o.betas, o.eps) == ("step", [0.9, 0.999], 1e-8)
    drop1, drop2 = round(0.6 * epochs), round(0.8 * epochs)
    marks = [0, drop1 - 1, drop1, drop2 - 1, drop2, epochs - 1]
    assert [lr_factor(e, o) for e in marks] == [1.0, 1.0, 0.5, 0.5, 0.25, 0.25]
    StereoObjective(cfg)  # the objective accepts the recipe
