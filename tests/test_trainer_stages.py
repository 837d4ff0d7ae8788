"""The trainer owns every optimiser step: objectives declare stages (their own networks and
optimisers), the trainer runs them before the main loss, follows their schedules and keeps
optimiser state out of best.pt. Toy networks, plus the endoscopic objective's declaration."""

import copy

import pytest
import torch
from torch import nn

from depthstream.core.checkpoint import load_checkpoint
from depthstream.training.trainer import (
    NonFiniteLossError,
    Stage,
    fit,
    lr_factor,
    set_stage_epoch,
    train_step,
)
from test_monocular_objective import _batch as plane_batch
from test_monocular_objective import _endo
from test_trainer import NoisyPairs, _cfg, _model


class StagedObjective(nn.Module):
    """MSE of the model, plus a stage that trains ``aux`` (SGD) to predict ``y`` alone.

    ``aux`` requires grad only inside its stage (the endoscopic objective's rule), so the
    trainer's optimiser never holds it; ``calls`` records the order of stage and main loss."""

    def __init__(self, lr=0.1, lr_at=None, poison_stage=False):
        super().__init__()
        torch.manual_seed(1)
        self.aux = nn.Linear(4, 4)
        self.aux.requires_grad_(False)
        self.optimizer = torch.optim.SGD(self.aux.parameters(), lr=lr)
        self.lr_at, self.poison_stage = lr_at, poison_stage
        self.calls, self.stage_lrs = [], []

    def stages(self):
        return [
            Stage("aux", self.aux_losses, self.optimizer, mode=self._aux_mode, lr_at=self.lr_at)
        ]

    def _aux_mode(self):
        objective = self

        class Mode:
            def __enter__(self):
                objective.aux.requires_grad_(True)

            def __exit__(self, *exc):
                objective.aux.requires_grad_(False)

        return Mode()

    def aux_losses(self, batch):
        self.calls.append("stage")
        self.stage_lrs.append(self.optimizer.param_groups[0]["lr"])
        loss = ((self.aux(batch["x"]) - batch["y"]) ** 2).mean()
        return {"loss": loss * float("nan") if self.poison_stage else loss}

    def get_extra_state(self):
        return {"optimizer": self.optimizer.state_dict()}

    def set_extra_state(self, state):
        self.optimizer.load_state_dict(state["optimizer"])

    def forward(self, model, batch):
        self.calls.append("main")
        loss = ((model(batch["x"]) - batch["y"]) ** 2).mean()
        return {"loss": loss}, {}


def _batch():
    g = torch.Generator().manual_seed(5)
    x = torch.randn(6, 4, generator=g)
    return {"x": x, "y": 3 * x + 1}


def test_stage_steps_its_own_network_first_and_the_main_optimiser_never_sees_it():
    model, objective, batch = _model(), StagedObjective(), _batch()
    params = list(model.parameters()) + [p for p in objective.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=0.05)
    assert {id(p) for p in objective.aux.parameters()}.isdisjoint(id(p) for p in params)
    # the expected update of each network, by hand: one SGD step on its own loss
    aux, net = copy.deepcopy(objective.aux).requires_grad_(True), copy.deepcopy(model)
    for module, loss, lr in (
        (aux, ((aux(batch["x"]) - batch["y"]) ** 2).mean(), 0.1),
        (net, ((net(batch["x"]) - batch["y"]) ** 2).mean(), 0.05),
    ):
        grads = torch.autograd.grad(loss, list(module.parameters()))
        with torch.no_grad():
            for p, g in zip(module.parameters(), grads, strict=True):
                p -= lr * g
    losses, _ = train_step(model, objective, batch, optimizer)
    assert objective.calls == ["stage", "main"]
    assert set(losses) == {"loss", "aux/loss"}
    for a, b in zip(objective.aux.parameters(), aux.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-7)
        assert a.grad is None and not a.requires_grad  # zeroed after its step, mode restored
    for a, b in zip(model.parameters(), net.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-7)


def test_a_non_finite_stage_loss_stops_before_any_parameter_moves():
    model, objective, batch = _model(), StagedObjective(poison_stage=True), _batch()
    before = [p.detach().clone() for p in [*model.parameters(), *objective.parameters()]]
    optimizer = torch.optim.SGD(model.parameters(), lr=0.05)
    with pytest.raises(NonFiniteLossError, match="the aux-stage loss became nan"):
        train_step(model, objective, batch, optimizer)
    after = [*model.parameters(), *objective.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))
    assert objective.calls == ["stage"] and not objective.aux.weight.requires_grad


def test_fit_sets_each_stage_lr_from_its_schedule_at_every_epoch(tmp_path):
    objective = StagedObjective(lr_at=lambda epoch: 0.1 * 0.5**epoch)
    fit(
        _cfg(tmp_path, "lr", **{"train.epochs": 3, "train.max_steps_per_epoch": 2}),
        _model(),
        objective,
        NoisyPairs(),
    )
    assert objective.stage_lrs == [0.1, 0.1, 0.05, 0.05, 0.025, 0.025]
    stage = objective.stages()[0]
    set_stage_epoch(stage, 10)
    assert objective.optimizer.param_groups[0]["lr"] == 0.1 * 0.5**10


def test_best_checkpoint_is_for_inference_and_last_checkpoint_resumes(tmp_path):
    run = fit(_cfg(tmp_path, "ck"), _model(), StagedObjective(), NoisyPairs())
    best, last = load_checkpoint(run / "best.pt"), load_checkpoint(run / "last.pt")
    assert {"optimizer", "scheduler", "rng"} <= set(last)
    assert "_extra_state" in last["objective"]  # the stage's optimiser, for a resumed run
    assert not {"optimizer", "scheduler", "rng", "scaler"} & set(best)
    assert set(best) == {"model", "objective", "trainer_state", "config"}
    assert set(best["objective"]) == {"aux.weight", "aux.bias"}
    for key, value in last["model"].items():  # no validation: best.pt is the last epoch's weights
        assert torch.equal(best["model"][key], value)
    assert best["trainer_state"]["epoch"] == 2


def test_endoscopic_objective_declares_its_correspondence_stage_and_forward_does_not_step():
    cfg, model, objective = _endo(seed=0)

    (stage,) = objective.stages()
    assert stage.name == "correspondence" and stage.optimizer is objective.flow_optimizer
    assert stage.grad_clip == cfg.optim.grad_clip
    # both stages follow the trainer's schedule (the paper: both drop x0.1 after 10 epochs)
    assert [stage.lr_at(e) for e in range(4)] == [
        cfg.optim.lr * lr_factor(e, cfg.optim) for e in range(4)
    ]
    objective.train()
    before = {k: v.clone() for k, v in objective.correspondence_net.state_dict().items()}
    losses, _ = objective(model, plane_batch(1))  # stage 2 only: the trainer runs stage 1
    assert not any(k.startswith("correspondence/") for k in losses)
    after = objective.correspondence_net.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert _endo(seed=0, depth_net=False, correspondence=False)[2].stages() == []
