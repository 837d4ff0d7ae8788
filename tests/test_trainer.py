"""The training loop on a toy problem: exact resumption, DDP equivalence (with and without
BatchNorm), non-finite guard, last.pt before validation, the validation score that picks best.pt."""

import json
import os
import socket

import pytest
import torch
import torch.multiprocessing as mp
from torch import nn
from torch.utils.data import Dataset

from depthstream.config import load_config
from depthstream.core.checkpoint import load_checkpoint
from depthstream.training.trainer import NonFiniteLossError, fit, lr_factor


class NoisyPairs(Dataset):
    """x → 3x + 1 with per-sample augmentation noise from a generator of (seed, epoch, index),
    the way the real datasets draw their augmentation (the trainer calls ``set_epoch``)."""

    def __init__(self, n=24, seed=3):
        g = torch.Generator().manual_seed(1)
        self.x = torch.randn(n, 4, generator=g)
        self.seed, self.epoch = seed, 0

    def set_epoch(self, epoch):
        self.epoch = epoch

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch * 10_007 + i)
        noise = 0.01 * torch.randn(4, generator=g)
        return {"x": self.x[i] + noise, "y": 3 * self.x[i] + 1}


class Mse:
    def __init__(self, poison_at=None):
        self.calls = 0
        self.poison_at = poison_at

    def __call__(self, model, batch):
        self.calls += 1
        loss = ((model(batch["x"]) - batch["y"]) ** 2).mean()
        if self.poison_at is not None and self.calls >= self.poison_at:
            loss = loss * float("nan")
        return {"loss": loss, "mse": loss.detach()}, {}


def _cfg(tmp_path, name, **extra):
    overrides = [
        f"train.out_dir={tmp_path / name}", "train.epochs=2", "train.batch_size=4", "train.device=cpu",
        "train.progress=false", "optim.lr=0.05", "train.seed=3", *[f"{k}={v}" for k, v in extra.items()],
    ]
    return load_config(None, overrides)


def _model():
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 4))


def test_loss_falls(tmp_path):
    run = fit(_cfg(tmp_path, "a", **{"train.epochs": 5}), _model(), Mse(), NoisyPairs())
    history = load_checkpoint(run / "last.pt")["trainer_state"]["history"]
    assert history[-1]["train_loss"] < 0.5 * history[0]["train_loss"]


def test_killed_mid_epoch_resumes_to_identical_weights(tmp_path):
    reference = fit(_cfg(tmp_path, "ref"), _model(), Mse(), NoisyPairs())

    class Killed(Exception):
        pass

    def kill_at_step_8(state):  # epoch 2, step 2 of 6: after the checkpoint of step 8
        if state.global_step == 8:
            raise Killed

    cfg = _cfg(tmp_path, "crash", **{"train.checkpoint_every": 2})
    with pytest.raises(Killed):
        fit(cfg, _model(), Mse(), NoisyPairs(), on_step=kill_at_step_8)
    saved = load_checkpoint(tmp_path / "crash" / "last.pt")["trainer_state"]
    assert (saved["epoch"], saved["step_in_epoch"]) == (1, 2)
    resumed_model = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 4))  # other init: weights come from the checkpoint
    fit(cfg, resumed_model, Mse(), NoisyPairs(), resume=True)
    a = load_checkpoint(reference / "last.pt")["model"]
    b = load_checkpoint(tmp_path / "crash" / "last.pt")["model"]
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_non_finite_loss_stops_and_keeps_last_checkpoint(tmp_path):
    cfg = _cfg(tmp_path, "nan", **{"train.checkpoint_every": 2})
    with pytest.raises(NonFiniteLossError, match="last good checkpoint"):
        fit(cfg, _model(), Mse(poison_at=4), NoisyPairs())
    ckpt = load_checkpoint(tmp_path / "nan" / "last.pt")
    assert ckpt["trainer_state"]["global_step"] == 2
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


def test_lr_schedules():
    cfg = load_config(None, ["optim.schedule=step", "optim.step_start=30", "optim.step_size=10", "optim.lr_decay=0.5"])
    assert [lr_factor(e, cfg.optim) for e in (0, 29, 30, 39, 40, 49)] == [1, 1, 0.5, 0.5, 0.25, 0.25]
    cfg = load_config(None)
    assert lr_factor(2, cfg.optim) == pytest.approx(0.96**2)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bn_model():
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(4, 8, bias=False), nn.BatchNorm1d(8), nn.Tanh(), nn.Linear(8, 4))  # no bias before BN: its gradient is 0 up to rounding, which Adam would amplify


def _ddp_bn_worker(rank, world, port, out_dir):
    """Two DDP runs of the BatchNorm model in one process group: sync_batchnorm on, then off."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    for sync in ("true", "false"):
        cfg = load_config(None, [f"train.out_dir={out_dir}/{sync}", "train.epochs=1", "train.batch_size=4", "train.device=cpu",
                                 "train.progress=false", "optim.lr=0.05", "train.seed=3", "train.max_steps_per_epoch=2",
                                 f"train.sync_batchnorm={sync}", "train.amp=false"])  # compared to fp32 rounding
        model = _bn_model()
        fit(cfg, model, Mse(), NoisyPairs(16))
        if rank == 0:
            torch.save(model.state_dict(), f"{out_dir}/{sync}/final_weights.pt")
    torch.distributed.barrier()
    torch.distributed.destroy_process_group()


def test_two_process_ddp_with_batchnorm_equals_one_process_only_with_sync_batchnorm(tmp_path):
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_bn_worker, args=(r, 2, port, tmp_path / "ddp")) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=240)
        assert p.exitcode == 0
    cfg = load_config(None, [f"train.out_dir={tmp_path / 'single'}", "train.epochs=1", "train.batch_size=8", "train.device=cpu",
                             "train.progress=false", "optim.lr=0.05", "train.seed=3", "train.max_steps_per_epoch=2",
                             "train.amp=false"])
    model = _bn_model()
    fit(cfg, model, Mse(), NoisyPairs(16))
    single = model.state_dict()
    synced = torch.load(tmp_path / "ddp" / "true" / "final_weights.pt", weights_only=True)
    plain = torch.load(tmp_path / "ddp" / "false" / "final_weights.pt", weights_only=True)
    assert set(synced) == set(single)  # SyncBatchNorm keeps BatchNorm's state-dict keys
    for key, value in single.items():  # weights after two steps and the running statistics
        assert torch.allclose(value.float(), synced[key].float(), atol=1e-5), key
    # each process normalising its own half of the batch is a different step
    differences = [float((single[k].float() - plain[k].float()).abs().max()) for k in single]
    assert max(differences) > 1e-3


def test_last_checkpoint_is_written_before_validation(tmp_path):
    class ValidationFailed(Exception):
        pass

    def failing_validation(model, loader):
        raise ValidationFailed

    cfg = _cfg(tmp_path, "v")
    with pytest.raises(ValidationFailed):
        fit(cfg, _model(), Mse(), NoisyPairs(), NoisyPairs(8), validate=failing_validation)
    state = load_checkpoint(tmp_path / "v" / "last.pt")["trainer_state"]
    assert (state["epoch"], state["step_in_epoch"], state["global_step"]) == (1, 0, 6)  # the epoch is kept


def test_best_checkpoint_follows_the_named_validation_score(tmp_path):
    scores = iter([3.0, 1.0, 2.0])

    def validate(model, loader):
        return {"photometric": next(scores), "abs_rel": 0.0, "loss": 0.0}  # only the named score counts

    validate.score = "photometric"
    cfg = _cfg(tmp_path, "s", **{"train.epochs": 3})
    run = fit(cfg, _model(), Mse(), NoisyPairs(), NoisyPairs(8), validate=validate)
    records = json.loads((run / "metrics.json").read_text())
    assert [r["score"] for r in records] == ["val_photometric"] * 3
    assert [r["best"] for r in records] == [True, True, False]
    assert [r["val_photometric"] for r in records] == [3.0, 1.0, 2.0]
    best = load_checkpoint(run / "best.pt")["trainer_state"]
    assert best["epoch"] == 2 and best["best_metric"] == 1.0
    # a resumed run reads the validation records back from metrics.json (last.pt predates them)
    scores = iter([0.5])
    cfg = _cfg(tmp_path, "s", **{"train.epochs": 4})
    fit(cfg, _model(), Mse(), NoisyPairs(), NoisyPairs(8), validate=validate, resume=True)
    records = json.loads((run / "metrics.json").read_text())
    assert [r.get("val_photometric") for r in records] == [3.0, 1.0, 2.0, 0.5]
    assert load_checkpoint(run / "best.pt")["trainer_state"]["epoch"] == 4


def _ddp_worker(rank, world, port, out_dir):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    cfg = load_config(None, [f"train.out_dir={out_dir}", "train.epochs=1", "train.batch_size=4", "train.device=cpu",
                             "train.progress=false", "optim.lr=0.05", "train.seed=3", "train.max_steps_per_epoch=1"])
    model = _model()
    fit(cfg, model, Mse(), NoisyPairs(8))
    if rank == 0:
        torch.save(model.state_dict(), f"{out_dir}/final_weights.pt")
    torch.distributed.barrier()  # rank 0 has saved its weights before either rank tears down
    torch.distributed.destroy_process_group()


def test_two_process_ddp_step_equals_one_process_with_the_combined_batch(tmp_path):
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_worker, args=(r, 2, port, tmp_path / "ddp")) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=240)
        assert p.exitcode == 0
    ddp_weights = torch.load(tmp_path / "ddp" / "final_weights.pt", weights_only=True)
    cfg = load_config(None, [f"train.out_dir={tmp_path / 'single'}", "train.epochs=1", "train.batch_size=8", "train.device=cpu",
                             "train.progress=false", "optim.lr=0.05", "train.seed=3", "train.max_steps_per_epoch=1"])
    model = _model()
    fit(cfg, model, Mse(), NoisyPairs(8))
    for key, value in model.state_dict().items():
        assert torch.allclose(value, ddp_weights[key], atol=1e-6), key
