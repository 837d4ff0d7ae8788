"""Monocular objectives (monodepth2, the endoscopic two-stage step), the pose predictor and
the endoscopic evaluations, on a textured plane seen by three cameras (64x64)."""

from __future__ import annotations

import dataclasses
import io
import math
import os
import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from torch import nn
from torch.utils.data import Dataset

from depthstream.config import from_dict, to_dict
from depthstream.core.checkpoint import save_checkpoint
from depthstream.data.formats.base import SplitEntry
from depthstream.data.sequences import resize_image
from depthstream.evaluation.endoscopy import evaluate_depth_scared, evaluate_ncc, evaluate_pose
from depthstream.evaluation.trajectory import read_tum
from depthstream.geometry import (
    backproject,
    invert_transform,
    matrix_to_euler,
    pose_from_euler,
    relative_pose,
    transform_points,
)
from depthstream.inference.pose import PosePredictor
from depthstream.models.depth_net import build_depth_net
from depthstream.models.pose import PoseNet, pose_source_target
from depthstream.training.monocular import (
    EndoscopicObjective,
    MonocularObjective,
)
from depthstream.training.trainer import build_optimizer, fit, train_step

H = W = 64
KMAT = torch.tensor([[48.0, 0.0, 31.5], [0.0, 48.0, 31.5], [0.0, 0.0, 1.0]])
PLANE_N = torch.tensor([0.0, -0.3, 1.0]) / math.sqrt(1.09)
PLANE_D = 2.0  # n · X = d in the world (= frame-0 camera)
MIN_DEPTH, MAX_DEPTH = 0.1, 100.0


def _texture(points: torch.Tensor) -> torch.Tensor:
    x, y = points[:, 0], points[:, 1]
    return torch.stack(
        [
            0.45 + 0.15 * torch.sin(11 * x + p) * torch.cos(9 * y - p) + 0.1 * torch.sin(7 * x - 13 * y + 2 * p)
            for p in (0.0, 1.0, 2.0)
        ],
        1,
    )


def _render(T_world_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(1, 3, H, W)`` image and ``(1, 1, H, W)`` depth of the plane from a camera-to-world pose."""
    R, t = T_world_cam[:, :3, :3], T_world_cam[:, :3, 3]
    rays = backproject(torch.ones(1, 1, H, W), KMAT[None])  # (1, 3, HW) in the camera
    n_cam = (R.transpose(1, 2) @ PLANE_N.view(1, 3, 1)).squeeze(-1)  # normal in the camera
    d_cam = PLANE_D - (PLANE_N * t).sum(-1)
    z = d_cam.view(1, 1, 1) / (n_cam.unsqueeze(1) @ rays)
    world = transform_points(T_world_cam, rays * z)
    return _texture(world).reshape(1, 3, H, W), z.reshape(1, 1, H, W)


def _motions(b: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-to-world poses of frames -1 and +1 for ``b`` samples (frame 0 is the world)."""
    prev = pose_from_euler(
        torch.tensor([[0.02, -0.03, 0.01], [-0.01, 0.02, 0.0]])[:b], torch.tensor([[-0.2, 0.05, -0.1], [0.15, -0.1, -0.1]])[:b]
    )
    nxt = pose_from_euler(
        torch.tensor([[-0.02, 0.03, -0.01], [0.015, -0.02, 0.01]])[:b], torch.tensor([[0.2, -0.05, 0.1], [-0.15, 0.1, 0.1]])[:b]
    )
    return prev, nxt


def _batch(b: int = 2) -> dict:
    prev, nxt = _motions(b)
    eye = torch.eye(4).expand(b, 4, 4).clone()
    images, depths, ctx = [], [], []
    for i in range(b):
        img, depth = _render(eye[i : i + 1])
        images.append(img)
        depths.append(depth)
        ctx.append(torch.stack([_render(prev[i : i + 1])[0][0], _render(nxt[i : i + 1])[0][0]]))
    return {
        "image": torch.cat(images),
        "depth": torch.cat(depths),
        "context": torch.stack(ctx),
        "K": KMAT.expand(b, 3, 3).clone(),
        "T_world_cam": eye,
        "context_poses": torch.stack([prev, nxt], 1),
    }


@pytest.fixture(scope="module")
def batch():
    return _batch(2)


@pytest.fixture(scope="module")
def batch1():
    return _batch(1)


def _cfg(name: str, **objective):
    return from_dict(
        {
            "data": {"format": "scared", "height": H, "width": W, "frame_offsets": [0, -1, 1]},
            "model": {
                "encoder": "endo_resnet18", "decoder": "endo", "num_scales": 5,
                "min_depth": MIN_DEPTH, "max_depth": MAX_DEPTH,
            },
            "objective": {"name": name, "pose_encoder": "resnet18", **objective},
            "optim": {"lr": 1e-3, "betas": [0.9, 0.99]},
            "train": {"device": "cpu"},
        }
    )


def _snapshot(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: p.detach().clone() for k, p in module.named_parameters()}


def _changed(before: dict, module: nn.Module) -> set[str]:
    return {k for k, p in module.named_parameters() if not torch.equal(before[k], p.detach())}


# --------------------------------------------------------------------------- monodepth2 objective


class _TrueDepth(nn.Module):
    """A depth "network" that returns the sigmoid map of the true depth."""

    def __init__(self, depth: torch.Tensor):
        super().__init__()
        self.depth = depth

    def forward(self, image):
        sigmoid = (1 / self.depth - 1 / MAX_DEPTH) / (1 / MIN_DEPTH - 1 / MAX_DEPTH)
        return {"disp": [sigmoid], "depth": self.depth, "state": None}


class _TruePose(nn.Module):
    """A pose "network" that recognises the frames and returns ``T_second_first`` as Euler + t."""

    transform = PoseNet.transform

    def __init__(self, frames: list[torch.Tensor], poses: list[torch.Tensor]):
        super().__init__()
        self.frames, self.poses = frames, poses

    def _which(self, x):
        return next(i for i, f in enumerate(self.frames) if torch.equal(f, x))

    def forward(self, first, second):
        T = relative_pose(self.poses[self._which(first)], self.poses[self._which(second)])
        return matrix_to_euler(T[:, :3, :3]), T[:, :3, 3]


def _true_pose_net(batch):
    ctx = batch["context"]
    frames = [batch["image"], ctx[:, 0], ctx[:, 1]]
    poses = [batch["T_world_cam"], batch["context_poses"][:, 0], batch["context_poses"][:, 1]]
    return _TruePose(frames, poses)


def test_monocular_objective_with_true_depth_and_pose_has_near_zero_photometric_loss(batch):
    objective = MonocularObjective(_cfg("monocular"))
    objective.pose_net = _true_pose_net(batch)
    model = _TrueDepth(batch["depth"])
    losses, out = objective(model, batch)
    assert float(losses["reprojection"]) < 0.01
    assert float(losses["automask"]) > 0.9  # the warped sources explain (almost) every pixel
    # each pose is T_source_target: the target synthesised from frame -1 matches the target
    inside = out["warped_valid"].bool().expand_as(out["warped"])
    assert (out["warped"] - batch["image"]).abs()[inside].mean() < 0.01
    for T, k in zip(out["poses"], (0, 1), strict=True):
        expected = relative_pose(batch["T_world_cam"], batch["context_poses"][:, k])
        torch.testing.assert_close(T, expected, atol=1e-5, rtol=0)
    # the wrong pair order (AF-SfMLearner trainer_end_to_end.py: predict_poses feeds
    # [frame f_i, frame 0] for every f_i and never inverts; monodepth2 trainer.py: predict_poses
    # feeds the earlier frame first and passes invert=(f_i < 0)) inverts the motion
    objective.pose_order = "pairs"
    wrong, _ = objective(model, batch)
    assert float(wrong["reprojection"]) > 5 * float(losses["reprojection"])


def test_monocular_objective_needs_context_frames():
    cfg = _cfg("monocular")
    cfg.data.frame_offsets = [0]
    with pytest.raises(ValueError, match="frame_offsets"):
        MonocularObjective(cfg)


# --------------------------------------------------------------------------- endoscopic two-stage objective


def _endo(seed: int = 0, depth_net: bool = True, **objective):
    torch.manual_seed(seed)
    cfg = _cfg("endoscopic", pose_encoder="endo_resnet18", **objective)
    return cfg, build_depth_net(cfg.model) if depth_net else None, EndoscopicObjective(cfg)


def test_endoscopic_loss_falls_when_overfitting_one_batch(batch1):
    cfg, model, objective = _endo()
    model.train(), objective.train()
    optimizer = build_optimizer(list(model.parameters()) + list(objective.parameters()), cfg.optim)
    history = []
    for _ in range(4):
        losses, out = train_step(model, objective, batch1, optimizer)
        history.append(float(losses["loss"]))
        assert "correspondence/loss" in losses
    assert history[-1] < 0.85 * history[0]
    assert out["depth"].shape == (1, 1, H, W)
    assert torch.equal(out["gt"], batch1["depth"])


def test_stage_one_trains_only_the_correspondence_net_and_stage_two_leaves_it(batch1):
    batch = batch1
    cfg, model, objective = _endo()
    model.train(), objective.train()
    optimizer = build_optimizer(list(model.parameters()) + list(objective.parameters()), cfg.optim)
    flow_ids = {id(p) for p in objective.correspondence_net.parameters()}
    assert not flow_ids & {id(p) for g in optimizer.param_groups for p in g["params"]}

    m0, o0 = _snapshot(model), _snapshot(objective)
    stage1 = objective.correspondence_step(batch)
    assert torch.isfinite(stage1["correspondence/loss"])
    assert _changed(m0, model) == set()
    others = [p for n, p in objective.named_parameters() if not n.startswith("correspondence_net.")]
    assert all(p.grad is None for p in [*model.parameters(), *others])  # nothing leaks into stage 2
    changed = _changed(o0, objective)
    assert changed and all(k.startswith("correspondence_net.") for k in changed)
    assert not any(p.requires_grad for p in objective.correspondence_net.parameters())
    assert not objective.correspondence_net.training

    m1, o1 = _snapshot(model), _snapshot(objective)
    losses, _ = objective.depth_losses(model, batch)
    optimizer.zero_grad()
    losses["loss"].backward()
    assert all(p.grad is None for p in objective.correspondence_net.parameters())
    optimizer.step()
    changed = _changed(o1, objective)
    assert not any(k.startswith("correspondence_net.") for k in changed)
    assert any(k.startswith("pose_net.") for k in changed)
    assert any(k.startswith("appearance_net.") for k in changed)
    assert _changed(m1, model)


def test_endoscopic_step_under_bf16_autocast_matches_fp32(batch1):
    """AMP: stage 1 runs in fp32 whatever the autocast (same loss to the bit), stage 2's loss
    under bf16 autocast stays within bf16 rounding of the fp32 one and is finite."""
    results = {}
    for amp in (None, torch.bfloat16):
        cfg, model, objective = _endo()
        model.train(), objective.train()
        optimizer = build_optimizer(list(model.parameters()) + list(objective.parameters()), cfg.optim)
        losses, _ = train_step(model, objective, batch1, optimizer, amp_dtype=amp)
        results[amp] = {k: float(v) for k, v in losses.items()}
    fp32, bf16 = results[None], results[torch.bfloat16]
    assert bf16["correspondence/loss"] == fp32["correspondence/loss"]
    assert math.isfinite(bf16["loss"])
    assert bf16["loss"] == pytest.approx(fp32["loss"], rel=0.05)


class _PlaneSamples(Dataset):
    """The two samples of :func:`_batch` (different camera motions) as a dataset."""

    def __init__(self):
        self.batch = _batch(2)

    def __len__(self):
        return 2

    def __getitem__(self, i):
        return {k: v[i] for k, v in self.batch.items()}


def _endoscopic_ddp_worker(rank: int, world: int, port: int, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    cfg, model, objective = _endo()
    train = dataclasses.replace(cfg.train, out_dir=out_dir, epochs=1, batch_size=1, max_steps_per_epoch=1,
                                progress=False, seed=3)
    fit(dataclasses.replace(cfg, train=train), model, objective, _PlaneSamples())
    torch.save({"model": dict(model.named_parameters()), "objective": dict(objective.named_parameters())},
               os.path.join(out_dir, f"rank{rank}.pt"))
    torch.distributed.barrier()  # rank 0 has saved its weights before either rank tears down
    torch.distributed.destroy_process_group()


def test_two_process_ddp_keeps_every_network_of_the_two_stage_step_in_sync(tmp_path):
    """Under DDP each process sees another sample; after the step (stage 1 with its hand-averaged
    flow gradients, stage 2 through the DDP wrappers) all four networks are equal on both ranks."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_endoscopic_ddp_worker, args=(r, 2, port, str(tmp_path))) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=300)
        assert p.exitcode == 0
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2)]
    _, model0, objective0 = _endo()  # the common initialisation
    initial = {"model": dict(model0.named_parameters()), "objective": dict(objective0.named_parameters())}
    for part in ("model", "objective"):
        for name, value in ranks[0][part].items():
            assert torch.equal(value, ranks[1][part][name]), f"{part}.{name} differs between the ranks"
    changed = {n.split(".")[0] for n, v in ranks[0]["objective"].items() if not torch.equal(v, initial["objective"][n])}
    assert {"correspondence_net", "pose_net", "appearance_net"} <= changed
    assert any(not torch.equal(v, initial["model"][n]) for n, v in ranks[0]["model"].items())


def test_flow_optimizer_state_round_trips_through_state_dict(batch1):
    batch = batch1
    _, _, a = _endo(seed=0, depth_net=False, appearance=False)
    a.train()
    a.correspondence_step(batch)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)  # what the trainer checkpoints under "objective"

    def restored(keep_optimizer: bool) -> EndoscopicObjective:
        buffer.seek(0)
        state = torch.load(buffer, weights_only=True)
        if not keep_optimizer:
            state["_extra_state"] = {}
        _, _, b = _endo(seed=7, depth_net=False, appearance=False)  # different initial weights, fresh optimiser
        b.load_state_dict(state)
        return b.train()

    b, fresh = restored(True), restored(False)
    assert b.flow_optimizer.state_dict()["state"][0]["step"] == 1
    for obj in (a, b, fresh):
        obj.correspondence_step(batch)
    for (name, pa), pb in zip(
        a.correspondence_net.named_parameters(), b.correspondence_net.parameters(), strict=True
    ):
        assert torch.equal(pa, pb), name
    # without the optimiser state the second step is a different one (Adam's moments restart)
    assert any(
        not torch.equal(pa, pf)
        for pa, pf in zip(a.correspondence_net.parameters(), fresh.correspondence_net.parameters(), strict=True)
    )


def test_set_epoch_follows_the_step_schedule():
    cfg = _cfg("endoscopic", appearance=False)
    cfg.optim.schedule, cfg.optim.step_start, cfg.optim.step_size, cfg.optim.lr_decay = "step", 10, 1000, 0.1
    objective = EndoscopicObjective(cfg)
    objective.set_epoch(9)
    assert objective.flow_optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    objective.set_epoch(10)
    assert objective.flow_optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)


# --------------------------------------------------------------------------- pose predictor


@pytest.mark.parametrize("name", ["endoscopic", "monocular"])
def test_pose_predictor_round_trip_matches_the_objective(tmp_path, batch, name):
    torch.manual_seed(0)
    cfg = _cfg(name, appearance=False, correspondence=False)
    objective = (EndoscopicObjective if name == "endoscopic" else MonocularObjective)(cfg)
    with torch.no_grad():  # a "trained" motion module: outputs well away from the identity
        objective.pose_net.decoder.pose2.weight.mul_(300.0)
        objective.pose_net.decoder.pose2.bias.normal_(0.0, 1.0)
    path = save_checkpoint(
        {"objective": objective.state_dict(), "config": to_dict(cfg), "input_size": [H, W]}, tmp_path / "best.pt"
    )
    predictor = PosePredictor.from_checkpoint(path, device="cpu")
    prev, cur = batch["context"][:1, 0], batch["image"][:1]
    objective.eval()
    with torch.no_grad():
        expected = pose_source_target(objective.pose_net, prev, cur, -1, objective.pose_order)[0].double()
    if name == "monocular":  # monodepth2 order: the net saw (prev, cur) and its output was inverted
        with torch.no_grad():
            torch.testing.assert_close(expected, invert_transform(objective.pose_net.transform(prev, cur))[0].double())
    got = torch.from_numpy(predictor.relative_pose(prev[0], cur[0]))
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=0)
    assert (got - torch.eye(4, dtype=torch.float64)).abs().max() > 1e-3
    with torch.no_grad():
        untrained = PoseNet("resnet18").eval().transform(prev, cur)[0].double()
    assert (got - untrained).abs().max() > 1e-3

    # native-resolution frames are resized to the training size like the datasets resize
    big_prev = (torch.rand(80, 96, 3) * 255).to(torch.uint8).numpy()
    big_cur = np.roll(big_prev, 3, axis=1)
    small = [resize_image(x, H, W) for x in (big_prev, big_cur)]
    torch.testing.assert_close(
        predictor.relative_pose(big_prev, big_cur), predictor.relative_pose(*small), atol=1e-5, rtol=0
    )


def test_pose_predictor_rejects_a_checkpoint_without_pose_net(tmp_path):
    cfg = _cfg("supervised")
    path = save_checkpoint({"objective": {}, "config": to_dict(cfg), "input_size": [H, W]}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="holds no pose network"):
        PosePredictor.from_checkpoint(path, device="cpu")


# --------------------------------------------------------------------------- endoscopic evaluation


class _Layout:
    """An in-memory layout: one sequence per item of ``frames`` (images, depths, poses)."""

    root = "memory"

    def __init__(self, images, depths, poses, K):
        self.images, self.depths, self.poses, self.K = images, depths, poses, K

    def sequences(self):
        return list(self.images)

    def num_frames(self, sequence):
        return len(self.images[sequence])

    def image(self, sequence, frame, side="l"):
        return self.images[sequence][frame]

    def intrinsics(self, sequence, side="l"):
        return self.K

    def depth(self, sequence, frame, side="l"):
        return self.depths[sequence][frame]

    def pose(self, sequence, frame):
        return None if self.poses is None else self.poses[sequence][frame]

    def stereo(self, sequence):
        return None

    def split(self, name):
        return [SplitEntry(s, f) for s in self.images for f in range(len(self.images[s]))]


def test_evaluate_depth_scared_scales_per_frame_and_caps_at_150mm():
    rng = np.random.default_rng(0)
    gt = [rng.uniform(10.0, 130.0, (16, 20)).astype(np.float32) for _ in range(2)]
    for d in gt:
        d[0, :5] = 0.0  # invalid
        d[1, :6] = 200.0  # beyond the 150 mm cap: not scored
    images = {"seq": [np.full((16, 20, 3), i, np.uint8) for i in range(2)]}
    layout = _Layout(images, {"seq": gt}, None, np.eye(3))
    scale = {0: 0.01, 1: 3.0}  # a different unknown scale per frame

    def scaled_gt(image):
        i = int(image[0, 0, 0])
        pred = gt[i] * scale[i]
        pred[1, :6] = 1e-4  # garbage where the GT is beyond the cap
        pred[0, :5] = 5.0
        return pred

    metrics = evaluate_depth_scared(scaled_gt, layout, layout.split("test")).accumulator.mean()
    assert metrics["abs_rel"] < 1e-6 and metrics["rmse"] < 1e-3 and metrics["a1"] == 1.0

    # predictions beyond the cap are clipped to 150 mm after scaling: a hand-computed abs_rel
    gt1 = [d.copy() for d in gt]
    for d in gt1:
        d[5, :4] = 140.0  # above every frame's median: scaling is unchanged
    layout1 = _Layout(images, {"seq": gt1}, None, np.eye(3))

    def too_far(image):
        i = int(image[0, 0, 0])
        pred = gt1[i] * scale[i]
        pred[5, :4] *= 10.0  # scaled back this is 1400 mm, clipped to 150
        return pred

    metrics = evaluate_depth_scared(too_far, layout1, layout1.split("test")).accumulator.mean()
    valid = [int(((d > 1e-3) & (d < 150)).sum()) for d in gt1]
    expected = np.mean([4 * (10.0 / 140.0) / n for n in valid])
    assert metrics["abs_rel"] == pytest.approx(expected, rel=1e-4)  # float32 rounding of the scaling


def _plane_sequence(num: int = 4):
    """uint8 frames, depths and camera-to-world poses of a camera sliding past the plane."""
    poses = [pose_from_euler(torch.tensor([[0.0, 0.01 * k, 0.0]]), torch.tensor([[0.08 * k, 0.0, 0.03 * k]])) for k in range(num)]
    frames, depths = [], []
    for T in poses:
        img, depth = _render(T)
        frames.append((img[0].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8))
        depths.append(depth[0, 0].numpy())
    return frames, depths, [T[0].double().numpy() for T in poses]


def test_evaluate_ncc_and_pose_with_the_true_geometry():
    frames, depths, poses = _plane_sequence()
    layout = _Layout({"s": frames}, {"s": depths}, {"s": poses}, KMAT.double().numpy())

    def index(image):
        return next(i for i, f in enumerate(frames) if np.array_equal(f, image))

    def true_depth(image):
        return depths[index(image)]

    def true_pose(prev, cur):  # T_prev_cur
        a, b = index(prev), index(cur)
        return (np.linalg.inv(poses[a]) @ poses[b])

    def no_motion(prev, cur):
        return np.eye(4)

    entries = [SplitEntry("s", f) for f in range(1, 4)]
    good = evaluate_ncc(true_depth, true_pose, layout, entries)["s"]
    still = evaluate_ncc(true_depth, no_motion, layout, entries)["s"]
    ahead = evaluate_ncc(true_depth, true_pose, layout, [SplitEntry("s", f) for f in range(3)], offset=1)["s"]
    assert good > 0.97 and ahead > 0.97
    assert still < good - 0.1

    report = evaluate_pose(true_pose, layout, "s", out_dir=None)
    assert report.ate_mean < 1e-9 and report.re_mean < 1e-6


def test_evaluate_pose_writes_tum_trajectories(tmp_path):
    frames, depths, poses = _plane_sequence(5)
    layout = _Layout({"d/k": frames}, {"d/k": depths}, {"d/k": poses}, KMAT.double().numpy())
    index = {f.tobytes(): i for i, f in enumerate(frames)}

    def half_scale(prev, cur):  # right rotation, translation at half scale: ATE aligns the scale
        T = np.linalg.inv(poses[index[prev.tobytes()]]) @ poses[index[cur.tobytes()]]
        T = T.copy()
        T[:3, 3] *= 0.5
        return T

    report = evaluate_pose(half_scale, layout, "d/k", out_dir=tmp_path)
    assert report.ate_mean < 1e-9 and report.re_mean < 1e-6
    _, pred = read_tum(report.paths["pred"])
    _, gt = read_tum(report.paths["gt"])
    assert report.paths["pred"].name == "d_k_pred.tum"
    torch.testing.assert_close(pred[:, :3, 3] * 2, gt[:, :3, 3], atol=1e-6, rtol=0)
    torch.testing.assert_close(pred[:, :3, :3], gt[:, :3, :3], atol=1e-6, rtol=0)
