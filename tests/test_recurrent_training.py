"""The recurrent paper's training strategy through the real training path, and online evaluation.

One tiny synthetic driving set (3 sequences x 8 frames at 64x96: train / val / test) and
the real Table 1 configs (``configs/recurrent``) run through ``train_experiment``:

* the "Baseline" row, one step;
* the "convGRU + weights + mod. 3 + ELU" row, stage 1 (learnable h0, encoder and decoder
  preloaded from the baseline), one step;
* its stage 2 (every part preloaded from stage 1, h0 frozen), one step, with the
  helpers of ``benchmarks/recurrent_table1.py``;
* ``depthstream evaluate CKPT --data ROOT --online`` on the stage-2 checkpoint.

Spies on ``preload_weights`` and ``fit`` see the network between its construction and
its first optimisation step; ``on_step`` sees its gradients after every step.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import depthstream.models.preload as preload_module
import depthstream.training.run as run_module
from bench_scripts import load_benchmark
from depthstream.config import load_config
from depthstream.core.checkpoint import load_checkpoint
from depthstream.data.formats import open_layout
from depthstream.data.synth import synthesize
from depthstream.evaluation.metrics import METRIC_NAMES, compute_depth_metrics

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs" / "recurrent"
ROW = CONFIGS / "convgru_weights_mod3_elu.yaml"
H, W = 64, 96
table1 = load_benchmark("recurrent_table1.py")


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("recurrent") / "kitti"
    synthesize("driving", root, sequences=3, frames=8, height=H, width=W, seed=0, progress=False, velodyne=False)
    return root


def _common(root: Path, out: Path) -> list[str]:
    return [
        f"data.root={root}", f"data.height={H}", f"data.width={W}", "data.depth_source=proj_depth",
        "data.num_workers=0", "train.device=cpu", "train.progress=false", "train.epochs=1",
        f"train.out_dir={out}",
    ]


def _snapshot(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@contextlib.contextmanager
def _spies(record: dict):
    """Record the model before / after ``preload_weights`` and when ``fit`` starts; the h0 gradients per step."""
    real_preload, real_fit = preload_module.preload_weights, run_module.fit

    def spy_preload(model, checkpoint, *args, **kwargs):
        record["before_preload"] = _snapshot(model)
        copied = real_preload(model, checkpoint, *args, **kwargs)
        record["copied"] = copied
        return copied

    def spy_fit(cfg, model, *args, **kwargs):
        record["model"] = model
        record["at_fit"] = _snapshot(model)
        return real_fit(cfg, model, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(preload_module, "preload_weights", spy_preload)
        mp.setattr(run_module, "fit", spy_fit)
        yield


def _on_step(record: dict):
    def on_step(_state) -> None:
        bottleneck = record["model"].bottleneck
        record.setdefault("h0_grads", []).append(
            [None if p.grad is None else p.grad.detach().clone() for p in bottleneck.initial_states]
        )
        record.setdefault("cell_grads", []).append(
            [None if p.grad is None else float(p.grad.abs().sum()) for p in bottleneck.cells.parameters()]
        )

    return on_step


@pytest.fixture(scope="module")
def baseline(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "baseline"
    cfg = load_config(CONFIGS / "baseline.yaml", [*_common(data, out), "train.batch_size=4"])
    torch.manual_seed(0)  # the network's initial weights (fit seeds everything else)
    run_module.train_experiment(cfg)
    return out / "best.pt"


def _clip_overrides(data: Path, out: Path) -> list[str]:
    return [*_common(data, out), "data.sequence_length=4", "train.batch_size=2"]


@pytest.fixture(scope="module")
def stage1(data, baseline, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("runs") / "stage1"
    cfg = load_config(ROW, [*_clip_overrides(data, out), f"model.init_from={baseline}"])
    record: dict = {"cfg": cfg, "out": out}
    torch.manual_seed(1)
    with _spies(record):
        run_module.train_experiment(cfg, on_step=_on_step(record))
    return record


@pytest.fixture(scope="module")
def stage2(data, stage1, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("runs") / "stage2"
    overrides = _clip_overrides(data, out) + table1.stage2_overrides(stage1["out"] / "best.pt", out, 1)
    cfg = load_config(ROW, overrides)
    record: dict = {"cfg": cfg, "out": out}
    torch.manual_seed(2)
    with _spies(record):
        run_module.train_experiment(cfg, on_step=_on_step(record))
    return record


def test_plus_weights_copies_the_baseline_encoder_and_decoder_exactly(baseline, stage1):
    source = load_checkpoint(baseline)["model"]
    before, at_fit = stage1["before_preload"], stage1["at_fit"]
    parts = [k for k in at_fit if k.startswith(("encoder.", "decoder."))]
    # the decoder input is 256 + 256 = 512 channels like the baseline's: the whole decoder is copied
    assert sorted(parts) == sorted(k for k in source if k.startswith(("encoder.", "decoder.")))
    assert sorted(stage1["copied"]) == sorted(parts)
    for name in parts:
        assert torch.equal(at_fit[name], source[name]), name
    # the copy did something: the fresh network's weights were not the baseline's
    changed = [n for n in parts if n.endswith("weight") and not torch.equal(before[n], source[n])]
    assert len(changed) == len([n for n in parts if n.endswith("weight")])
    # the recurrent block starts fresh: h0 at zero, cell weights as initialised
    bottleneck = [k for k in at_fit if k.startswith("bottleneck.")]
    assert bottleneck and all(torch.equal(at_fit[k], before[k]) for k in bottleneck)
    assert all(not at_fit[k].any() for k in bottleneck if "initial_states" in k)


def test_learnable_h0_gets_gradients_in_stage_1(stage1):
    model = stage1["model"]
    h0 = list(model.bottleneck.initial_states)
    assert len(h0) == 2 and all(p.requires_grad for p in h0)  # h1 and h2 of the two ConvGRU layers
    assert stage1["h0_grads"], "no training step ran"
    for grads in stage1["h0_grads"]:
        assert all(g is not None and g.abs().sum() > 0 for g in grads)
    # and the optimiser used them: the learnt h0 moved away from its zero start
    trained = load_checkpoint(stage1["out"] / "last.pt")["model"]
    for i in range(2):
        assert trained[f"bottleneck.initial_states.{i}"].abs().max() > 0


def test_stage_2_starts_from_every_stage_1_part_and_freezes_h0(stage1, stage2):
    source = load_checkpoint(stage1["out"] / "best.pt")["model"]
    at_fit = stage2["at_fit"]
    assert sorted(at_fit) == sorted(source)
    for name, value in source.items():  # encoder, recurrent cells, h0 and decoder
        assert torch.equal(at_fit[name], value), name
    h0_names = [f"bottleneck.initial_states.{i}" for i in range(2)]
    assert all(source[n].abs().max() > 0 for n in h0_names)  # a learnt, non-zero h0 is what is carried

    model = stage2["model"]
    assert all(not p.requires_grad for p in model.bottleneck.initial_states)
    assert stage2["h0_grads"], "no training step ran"
    for grads, cell_grads in zip(stage2["h0_grads"], stage2["cell_grads"], strict=True):
        assert all(g is None for g in grads)  # h0: no gradient at all
        assert all(g is not None for g in cell_grads) and sum(cell_grads) > 0  # the cells still learn
    trained = load_checkpoint(stage2["out"] / "last.pt")["model"]
    for name in h0_names:
        assert torch.equal(trained[name], source[name])
    cells = [n for n in source if n.startswith("bottleneck.cells.")]
    assert any(not torch.equal(trained[n], source[n]) for n in cells)


@pytest.fixture(scope="module")
def lively_checkpoint(stage2, tmp_path_factory) -> Path:
    """The stage-2 checkpoint with weights under which the state visibly changes the depth.

    After one step the tiny network still predicts about the maximum depth everywhere, so
    the carried state moves the metrics by only ~1e-6. Here the decoder and the recurrent
    convolutions get variance-preserving init and the heads a small gain and a bias that puts
    the depth near 12 m (as tests/test_streaming.py does); everything else in the file stays.
    """
    from depthstream.core.checkpoint import save_checkpoint
    from depthstream.models.depth_net import DepthNet

    payload = load_checkpoint(stage2["out"] / "best.pt")
    model = DepthNet.from_payload(payload)
    torch.manual_seed(0)
    with torch.no_grad():
        for module in model.decoder.modules():
            if isinstance(module, torch.nn.Conv2d):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                torch.nn.init.zeros_(module.bias)
        for head in model.decoder.heads:
            head[1].weight.mul_(0.02)
            head[1].bias.fill_(-4.9)  # sigmoid 0.0074: depth 1 / (a σ + b) ≈ 12 m
        for module in model.bottleneck.modules():
            if isinstance(module, torch.nn.Conv2d):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="linear")
    payload["model"] = model.state_dict()
    path = tmp_path_factory.mktemp("lively") / "best.pt"
    save_checkpoint(payload, path)
    return path


def _manual_online(checkpoint: Path, root: Path, reset_every_frame: bool) -> tuple[dict[str, float], int]:
    """Stream each test sequence through Streamer, score the split's frames with compute_depth_metrics."""
    from depthstream.inference.predictor import DepthPredictor
    from depthstream.inference.streaming import Streamer

    predictor = DepthPredictor.from_checkpoint(checkpoint, device="cpu")
    streamer = Streamer(predictor.model, input_size=predictor.input_size, device=predictor.device, runner=predictor.runner)
    layout = open_layout("kitti_raw", str(root), depth_source="proj_depth")
    entries = layout.split("test")
    scored = {(e.sequence, e.frame) for e in entries}
    rows = []
    for sequence in sorted({e.sequence for e in entries}):
        streamer.reset()
        for frame in range(layout.num_frames(sequence)):
            if reset_every_frame:
                streamer.reset()
            pred = streamer.step(layout.image(sequence, frame))
            if (sequence, frame) in scored:
                gt = layout.depth(sequence, frame)
                rows.append(compute_depth_metrics(pred, gt, min_depth=1e-3, max_depth=80.0, crop="garg"))
    return {k: float(np.mean([r[k] for r in rows])) for k in METRIC_NAMES}, len(entries)


def test_cli_online_evaluation_scores_every_test_frame_carrying_the_state(data, lively_checkpoint, tmp_path):
    from depthstream.cli import main

    checkpoint = lively_checkpoint
    out = tmp_path / "eval"
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        code = main(["evaluate", str(checkpoint), "--data", str(data), "--online", "--out", str(out), "--device", "cpu",
                     # Table 1's runner's protocol, which _manual_online scores by hand: proj_depth GT in
                     # (1e-3, 80), Garg crop, depth resized
                     *table1.DENSE_GT_PROTOCOL])
    assert code == 0, captured.getvalue()
    reported = json.loads((out / "metrics.json").read_text())["all"]

    carried, num_test = _manual_online(checkpoint, data, reset_every_frame=False)
    fresh, _ = _manual_online(checkpoint, data, reset_every_frame=True)
    assert reported["count"] == num_test == 6  # every test frame (1..6 of the test sequence) is scored
    for key in METRIC_NAMES:
        assert reported[key] == pytest.approx(carried[key], rel=1e-9, abs=1e-12), key
    # carrying the state matters (3.6e-4 relative on these weights), 1e5 x the tolerance above:
    # an evaluation that restarts the state at every frame fails the equality
    change = max(abs(carried[k] - fresh[k]) / abs(carried[k]) for k in ("abs_rel", "rmse", "rmse_log"))
    assert change > 1e-5, (carried, fresh)


def _row_net(stem: str) -> torch.nn.Module:
    """The network of a Table 1 row's config, freshly initialised (no preloading)."""
    import dataclasses

    from depthstream.models.depth_net import build_depth_net

    cfg = load_config(CONFIGS / f"{stem}.yaml").model
    return build_depth_net(dataclasses.replace(cfg, init_from=None))


def test_clip_training_normalises_over_every_frame_of_the_clip_as_the_baseline_over_its_batch():
    # One clip of 4 frames at batch 1 (the Table 1 runner's --clip-batch 1): the encoder's batch
    # norm must see the clip's 4 frames together, as the per-frame baseline sees its frame batch,
    # not 4 single frames one after the other (statistics of one image each).
    from depthstream.models.sequence import forward_clip, forward_clip_batched
    from depthstream.training.supervised import forward_frames

    torch.manual_seed(0)
    net = _row_net("convgru_weights_mod3").train()
    reference = _row_net("convgru_weights_mod3").train()
    reference.load_state_dict(net.state_dict())
    clip = torch.rand(1, 4, 3, H, W, generator=torch.Generator().manual_seed(3))
    out = forward_frames(net, clip)
    reference.encoder(clip.flatten(0, 1))  # the baseline's forward of the same 4 frames as one batch
    norms = [(a, b) for a, b in zip(net.encoder.modules(), reference.encoder.modules(), strict=True)
             if isinstance(a, torch.nn.BatchNorm2d)]
    assert norms
    for ours, baseline_like in norms:
        torch.testing.assert_close(ours.running_mean, baseline_like.running_mean, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(ours.running_var, baseline_like.running_var, atol=1e-6, rtol=1e-5)
    assert out["depth"].shape == (4, 1, H, W)
    # in eval mode the batched clip forward is the frame-by-frame loop streaming must equal
    net.eval()
    with torch.no_grad():
        looped, _, loop_state = forward_clip(net, clip)
        batched, _, batch_state = forward_clip_batched(net, clip)
    torch.testing.assert_close(batched, looped, atol=1e-5, rtol=0)
    for a, b in zip(batch_state, loop_state, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


def test_residual_start_makes_plus_weights_begin_as_the_baseline():
    # "+ weights" with model.bottleneck_args.residual: the decoder input is Z_t + P(H2_t ⊕ u_t) with
    # P zero at initialisation, so on every frame of a clip the preloaded network predicts exactly
    # the baseline's depth; the paper's form (eq. 12) feeds the preloaded decoder H2_t ⊕ u_t,
    # nothing like the ResNet features Z_t it was trained on.
    from depthstream.models.preload import preload_weights
    from depthstream.models.sequence import forward_clip

    torch.manual_seed(0)
    baseline_net = _row_net("baseline").eval()
    clip = torch.rand(2, 3, 3, H, W, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        expected = torch.stack([baseline_net(clip[:, t])["depth"] for t in range(3)], dim=1)
        z = baseline_net.encoder(clip[:, 0])[-1]
    inputs = {}
    for stem in ("convgru_weights_mod3_residual", "convgru_weights_mod3"):
        net = _row_net(stem).eval()
        preload_weights(net, {"model": baseline_net.state_dict()})
        with torch.no_grad():
            depths, _, _ = forward_clip(net, clip)
            inputs[stem] = net.bottleneck(net.encoder(clip[:, 0]), None)[0][-1]
        if stem == "convgru_weights_mod3_residual":
            torch.testing.assert_close(depths, expected, atol=1e-6, rtol=0)
    torch.testing.assert_close(inputs["convgru_weights_mod3_residual"], z, atol=0, rtol=0)
    paper_form = inputs["convgru_weights_mod3"]
    assert paper_form.shape == z.shape and float((paper_form - z).abs().mean() / z.abs().mean()) > 0.5
    # the projection gets a gradient at the first step, so the recurrent block can leave the start
    net = _row_net("convgru_weights_mod3_residual").train()
    forward_clip(net, clip)[0].mean().backward()
    assert float(net.bottleneck.residual.weight.grad.abs().sum()) > 0


def test_batched_clip_forward_keeps_a_bottleneck_that_changes_another_level():
    # clip_maps_batched copies only the levels the bottleneck changes: an ASPP on the
    # second-deepest level (not the deepest, as the recurrent block) must reach the decoder too,
    # so the batched clip forward equals the frame-by-frame loop in eval mode.
    from depthstream.config import ModelConfig
    from depthstream.models.depth_net import build_depth_net
    from depthstream.models.sequence import forward_clip, forward_clip_batched

    torch.manual_seed(0)
    cfg = ModelConfig(
        encoder="resnet18",
        bottleneck="aspp",
        bottleneck_args={"level": -2, "rates": [1, 2], "out_channels": 32, "image_pooling": False},
    )
    net = build_depth_net(cfg).eval()
    clip = torch.rand(2, 3, 3, 64, 96, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        looped, _, _ = forward_clip(net, clip)
        batched, _, _ = forward_clip_batched(net, clip)
    # (the ASPP's 32 channels replace that level's 256: a decoder fed the raw level cannot run)
    assert net.bottleneck.out_channels[-2] != net.encoder.num_ch_enc[-2]
    torch.testing.assert_close(batched, looped, atol=1e-5, rtol=0)
