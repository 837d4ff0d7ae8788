"""ConvGRU / ConvLSTM cells (eqs. 3-4), temporal modifications (eqs. 8-12), recurrent bottleneck."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from depthstream.config import ConfigError
from depthstream.models.bottlenecks.recurrent import ConvGRUCell, ConvLSTMCell, RecurrentBottleneck
from depthstream.models.bottlenecks.temporal import (
    TemporalFusion,
    attend,
    attention_context,
    attention_weights,
    push_history,
)
from depthstream.models.registry import BOTTLENECKS, lookup

IN_CH = [4, 6, 8]  # a tiny 3-level pyramid, deepest has 8 channels



def _pyramid(batch: int = 2, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [
        torch.randn(batch, 4, 8, 12, generator=g),
        torch.randn(batch, 6, 4, 6, generator=g),
        torch.randn(batch, 8, 2, 3, generator=g).relu(),  # encoder output is post-ReLU
    ]


def _sigmoid(v: float) -> float:
    return 1.0 / (1.0 + math.exp(-v))


def _elu(v: float) -> float:
    return v if v > 0 else math.exp(v) - 1.0


def _set_gate(cell, name: str, w_x: float, w_h: float, b: float) -> None:
    gate = cell.gate(name)
    with torch.no_grad():
        gate.w_x.fill_(w_x)
        gate.w_h.fill_(w_h)
        gate.b.fill_(b)


# ----------------------------------------------------------------------------- ConvGRU


def test_convgru_zero_update_gate_returns_previous_state_exactly():
    torch.manual_seed(0)
    cell = ConvGRUCell(5, 3, kernel_size=3)
    with torch.no_grad():
        cell.gate("z").b.fill_(-1e4)  # z = sigmoid(... - 1e4) = 0 exactly
    x = torch.randn(2, 5, 6, 7)
    h = torch.randn(2, 3, 6, 7)
    assert torch.equal(cell(x, h), h)


def test_convgru_full_update_gate_gives_candidate_of_eq4():
    """z = 1: H_t = act(W_x * X + W_h * (r o H_{t-1}) + b_h), recomputed with F.conv2d on the gate views."""
    torch.manual_seed(1)
    cell = ConvGRUCell(5, 3, kernel_size=3)
    with torch.no_grad():
        cell.gate("z").b.fill_(1e4)
    x = torch.randn(2, 5, 6, 7)
    h = torch.randn(2, 3, 6, 7)
    gr, gh = cell.gate("r"), cell.gate("h")
    r = torch.sigmoid(F.conv2d(x, gr.w_x, gr.b, padding=1) + F.conv2d(h, gr.w_h, padding=1))
    expected = torch.tanh(F.conv2d(x, gh.w_x, gh.b, padding=1) + F.conv2d(r * h, gh.w_h, padding=1))
    torch.testing.assert_close(cell(x, h), expected, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("activation", ["tanh", "elu"])
def test_convgru_hand_set_weights(activation):
    """1x1 kernels, one channel, distinct numbers per gate: H_t by hand from eq. 4."""
    cell = ConvGRUCell(1, 1, kernel_size=1, activation=activation)
    _set_gate(cell, "z", 0.5, -1.0, 0.2)
    _set_gate(cell, "r", -0.3, 0.8, 0.1)
    _set_gate(cell, "h", 1.5, 2.0, -0.4)
    X, H = -1.2, 0.7
    act = math.tanh if activation == "tanh" else _elu
    z = _sigmoid(0.5 * X - 1.0 * H + 0.2)
    r = _sigmoid(-0.3 * X + 0.8 * H + 0.1)
    cand = act(1.5 * X + 2.0 * (r * H) - 0.4)
    expected = (1 - z) * H + z * cand
    out = cell(torch.full((1, 1, 2, 2), X), torch.full((1, 1, 2, 2), H))
    torch.testing.assert_close(out, torch.full((1, 1, 2, 2), expected), atol=1e-6, rtol=0)


def test_elu_and_tanh_candidates_differ_where_expected():
    """z = 1 and candidate = act(X): equal at 0, ELU = X for X > 0 and e^X - 1 for X < 0."""
    xs = torch.tensor([-2.0, -0.5, 0.0, 0.5, 2.0]).reshape(1, 1, 1, 5)
    outs = {}
    for act in ("tanh", "elu"):
        cell = ConvGRUCell(1, 1, kernel_size=1, activation=act)
        _set_gate(cell, "z", 0.0, 0.0, 1e4)
        _set_gate(cell, "r", 0.0, 0.0, 0.0)
        _set_gate(cell, "h", 1.0, 0.0, 0.0)
        outs[act] = cell(xs, torch.zeros_like(xs)).detach().flatten()
    torch.testing.assert_close(outs["tanh"], torch.tanh(xs).flatten())
    torch.testing.assert_close(outs["elu"], F.elu(xs).flatten())
    assert outs["elu"][2] == outs["tanh"][2] == 0
    assert outs["elu"][4] == pytest.approx(2.0) and outs["tanh"][4] < 1.0  # ELU is unbounded above
    assert outs["elu"][0] > outs["tanh"][0]  # e^-2 - 1 = -0.865 > tanh(-2) = -0.964


# ----------------------------------------------------------------------------- ConvLSTM


@pytest.mark.parametrize("activation", ["tanh", "elu"])
def test_convlstm_hand_set_weights_follow_eq3(activation):
    cell = ConvLSTMCell(1, 1, kernel_size=1, activation=activation)
    _set_gate(cell, "f", 0.5, -1.0, 0.1)
    _set_gate(cell, "i", -0.2, 0.4, 0.3)
    _set_gate(cell, "o", 1.0, 0.5, -0.5)
    _set_gate(cell, "c", 0.7, -0.6, 0.2)
    X, H, C = 2.0, 0.5, -0.3
    act = math.tanh if activation == "tanh" else _elu
    f = _sigmoid(0.5 * X - 1.0 * H + 0.1)
    i = _sigmoid(-0.2 * X + 0.4 * H + 0.3)
    o = _sigmoid(1.0 * X + 0.5 * H - 0.5)
    c_tilde = act(0.7 * X - 0.6 * H + 0.2)
    c_new = f * C + i * c_tilde
    h_new = o * act(c_new)
    shape = (1, 1, 2, 3)
    h_out, c_out = cell(torch.full(shape, X), torch.full(shape, H), torch.full(shape, C))
    torch.testing.assert_close(c_out, torch.full(shape, c_new), atol=1e-6, rtol=0)
    torch.testing.assert_close(h_out, torch.full(shape, h_new), atol=1e-6, rtol=0)


def test_convlstm_closed_forget_and_input_gates_zero_the_cell():
    cell = ConvLSTMCell(2, 2, kernel_size=3)
    with torch.no_grad():
        cell.gate("f").b.fill_(-1e4)
        cell.gate("i").b.fill_(-1e4)
    x, h, c = torch.randn(1, 2, 4, 4), torch.randn(1, 2, 4, 4), torch.randn(1, 2, 4, 4)
    h_new, c_new = cell(x, h, c)
    assert torch.equal(c_new, torch.zeros_like(c))
    assert torch.equal(h_new, torch.zeros_like(h))


def test_cells_reject_bad_arguments():
    with pytest.raises(ValueError, match="activation"):
        ConvGRUCell(1, 1, activation="relu")
    with pytest.raises(ValueError, match="kernel_size"):
        ConvLSTMCell(1, 1, kernel_size=2)
    with pytest.raises(ValueError, match="gate"):
        ConvGRUCell(1, 1).gate("f")


# ----------------------------------------------------------------------------- attention


def _onehot_states(scores_per_slot: list[float]) -> tuple[torch.Tensor, torch.Tensor]:
    """h1_t = ones over 4 positions; past slot s = a constant chosen so that the dot product is the score."""
    h1_t = torch.ones(1, 1, 2, 2)
    # (1, k, 1, 2, 2)
    past = torch.stack([torch.full((1, 2, 2), s / 4.0) for s in scores_per_slot]).unsqueeze(0)
    return h1_t, past


def test_attention_weights_are_eq10_and_favour_the_most_similar_state():
    h1_t, past = _onehot_states([3.0, 1.0, 2.0])
    w = attention_weights(h1_t, past, torch.ones(1, 3))
    torch.testing.assert_close(w, torch.tensor([[0.5, 1 / 6, 1 / 3]]))
    assert int(w.argmax()) == 0

    w = attention_weights(h1_t, past, torch.tensor([[1.0, 1.0, 0.0]]))  # slot 3 not yet filled
    torch.testing.assert_close(w, torch.tensor([[0.75, 0.25, 0.0]]))


def test_attention_weights_sum_to_one_over_valid_slots_random():
    g = torch.Generator().manual_seed(3)
    h1_t = torch.randn(4, 3, 2, 3, generator=g)
    past = torch.randn(4, 3, 3, 2, 3, generator=g)
    valid = torch.tensor([[1.0, 1, 1], [1, 1, 0], [1, 0, 0], [0, 0, 0]])
    w = attention_weights(h1_t, past, valid)
    assert (w >= 0).all()
    torch.testing.assert_close(w.sum(1), torch.tensor([1.0, 1.0, 1.0, 0.0]))
    assert (w[valid == 0] == 0).all()


def test_attention_weights_negative_and_zero_sums_give_no_nan():
    h1_t, past = _onehot_states([-1.0, 2.0, -3.0])  # mixed signs: negatives clamped at 0
    torch.testing.assert_close(
        attention_weights(h1_t, past, torch.ones(1, 3)), torch.tensor([[0.0, 1.0, 0.0]])
    )

    h1_t, past = _onehot_states([-1.0, -2.0, -3.0])  # all negative: uniform over valid slots
    torch.testing.assert_close(
        attention_weights(h1_t, past, torch.tensor([[1.0, 1.0, 0.0]])),
        torch.tensor([[0.5, 0.5, 0.0]]),
    )

    h1_t = torch.zeros(1, 1, 2, 2, requires_grad=True)  # all-zero scores: uniform, finite gradients
    past = torch.randn(1, 3, 1, 2, 2, requires_grad=True)
    w = attention_weights(h1_t, past, torch.ones(1, 3))
    torch.testing.assert_close(w, torch.full((1, 3), 1 / 3))
    u = attention_context(w, past)
    u.sum().backward()
    assert torch.isfinite(h1_t.grad).all() and torch.isfinite(past.grad).all()

    # no valid slot
    w = attention_weights(torch.randn(1, 1, 2, 2), past.detach(), torch.zeros(1, 3))
    assert torch.equal(w, torch.zeros(1, 3))


def test_attention_context_is_weighted_sum_eq11():
    # (1, 3, 2, 1, 1)
    past = torch.stack([torch.full((2, 1, 1), v) for v in (1.0, 10.0, 100.0)]).unsqueeze(0)
    u = attention_context(torch.tensor([[0.5, 0.25, 0.25]]), past)
    torch.testing.assert_close(u, torch.full((1, 2, 1, 1), 0.5 + 2.5 + 25.0))


def test_attend_without_past_returns_current_layer2_state():
    h1, h2 = torch.randn(2, 3, 2, 2), torch.randn(2, 5, 2, 2)
    past_h1, past_h2 = torch.randn(2, 3, 3, 2, 2), torch.randn(2, 3, 5, 2, 2)
    valid = torch.tensor([[0.0, 0, 0], [1, 0, 0]])
    u = attend(h1, h2, past_h1, past_h2, valid)
    assert torch.equal(u[0], h2[0])  # no past: u_t = H2_t
    torch.testing.assert_close(u[1], past_h2[1, 0])  # one valid slot: weight 1 on it


def test_push_history_shifts_slots():
    hist = torch.arange(3.0).reshape(1, 3)
    assert push_history(hist, torch.tensor([9.0])).tolist() == [[9.0, 0.0, 1.0]]


# ----------------------------------------------------------------------------- bottleneck


def _run(bottleneck, frames, state=None):
    outs = []
    for feats in frames:
        out, state = bottleneck(feats, state)
        outs.append(out)
    return outs, state


@pytest.mark.parametrize(
    ("modification", "cell", "deepest"),
    [
        ("none", "convgru", 8),
        ("concat", "convgru", 16),
        ("fusion", "convlstm", 8),
        ("attention", "convlstm", 16),
    ],
)
def test_out_channels_and_skip_levels(modification, cell, deepest):
    torch.manual_seed(0)
    b = RecurrentBottleneck(IN_CH, cell=cell, modification=modification)
    feats = _pyramid()
    out, state = b(feats)
    assert b.out_channels == [4, 6, deepest]
    assert [f.shape[1] for f in out] == b.out_channels
    for a, o in zip(feats[:-1], out[:-1], strict=True):
        assert o is a  # skip levels go straight to the decoder (Figure 3)
    assert len(state) == len(b.state_names)


def test_none_modification_is_the_cell_hidden_state():
    torch.manual_seed(0)
    b = RecurrentBottleneck(IN_CH, cell="convlstm", hidden_channels=5)
    frames = [_pyramid(seed=s) for s in range(3)]
    outs, _ = _run(b, frames)
    h = c = torch.zeros(2, 5, 2, 3)
    for feats, out in zip(frames, outs, strict=True):
        h, c = b.cells[0](feats[-1], h, c)
        torch.testing.assert_close(out[-1], h)


def test_concat_and_fusion_use_previous_hidden_state():
    torch.manual_seed(0)
    concat = RecurrentBottleneck(IN_CH, modification="concat")
    fusion = RecurrentBottleneck(IN_CH, modification="fusion")
    fusion.cells.load_state_dict(concat.cells.state_dict())
    torch.nn.init.normal_(fusion.fusion.conv.weight)
    torch.nn.init.normal_(fusion.fusion.conv.bias)
    frames = [_pyramid(seed=s) for s in range(3)]
    c_outs, _ = _run(concat, frames)
    f_outs, _ = _run(fusion, frames)
    assert torch.equal(c_outs[0][-1][:, 8:], torch.zeros(2, 8, 2, 3))  # H_0 = h0 = zeros
    for t in (1, 2):
        torch.testing.assert_close(c_outs[t][-1][:, 8:], c_outs[t - 1][-1][:, :8])  # H_t ⊕ H_{t-1}
    for t in range(3):
        conv = fusion.fusion.conv
        torch.testing.assert_close(f_outs[t][-1], F.conv2d(c_outs[t][-1], conv.weight, conv.bias))


def test_fusion_starts_as_identity_on_current_state():
    fusion = TemporalFusion(3)
    h, hp = torch.randn(1, 3, 2, 2), torch.randn(1, 3, 2, 2)
    torch.testing.assert_close(fusion(h, hp), h)


def test_attention_bottleneck_matches_eqs_9_to_12_over_a_sequence():
    """k = 2 over 5 frames: the window, slot order and first-frame rule against an explicit loop."""
    torch.manual_seed(0)
    b = RecurrentBottleneck(
        IN_CH, cell="convgru", modification="attention", attention_k=2, activation="elu"
    )
    frames = [_pyramid(batch=1, seed=s) for s in range(5)]
    outs, state = _run(b, frames)
    assert b.state_names == ("h1", "h2", "past_h1", "past_h2", "past_valid")
    h1s, h2s = [], []
    h1 = h2 = torch.zeros(1, 8, 2, 3)
    for t, feats in enumerate(frames):
        h1 = b.cells[0](feats[-1], h1)
        h2 = b.cells[1](h1, h2)
        past = list(range(max(0, t - 2), t))[::-1]  # t-1, t-2
        if not past:
            u = h2
        else:
            scores = torch.stack([(h1 * h1s[p]).sum().clamp_min(0) for p in past])
            alpha = (
                scores / scores.sum()
                if scores.sum() > 0
                else torch.full_like(scores, 1 / len(past))
            )
            u = sum(a * h2s[p] for a, p in zip(alpha, past, strict=True))
        h1s.append(h1)
        h2s.append(h2)
        assert torch.isfinite(outs[t][-1]).all()
        torch.testing.assert_close(outs[t][-1], torch.cat([h2, u], 1), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(state[2][:, 0], h1s[-1])
    torch.testing.assert_close(state[3][:, 1], h2s[-2])
    assert state[4].tolist() == [[1.0, 1.0]]


def test_explicit_initial_state_equals_none():
    torch.manual_seed(0)
    b = RecurrentBottleneck(IN_CH, cell="convlstm", modification="attention", learnable_h0=True)
    with torch.no_grad():
        for p in b.initial_states:
            p.normal_()
    feats = _pyramid()
    out_none, st_none = b(feats, None)
    out_init, st_init = b(feats, b.initial_state(2, (2, 3)))
    torch.testing.assert_close(out_none[-1], out_init[-1], atol=0, rtol=0)
    for a, c in zip(st_none, st_init, strict=True):
        assert torch.equal(a, c)


def test_learnable_h0_stage1_trains_and_stage2_freezes():
    torch.manual_seed(0)
    b = RecurrentBottleneck(IN_CH, cell="convlstm", learnable_h0=True, h0_size=[2, 3])
    assert [tuple(p.shape) for p in b.initial_states] == [(8, 2, 3), (8, 2, 3)]
    frames = [_pyramid(seed=s) for s in range(2)]
    outs, _ = _run(b, frames)
    sum(o[-1].square().sum() for o in outs).backward()
    grads = [p.grad for p in b.initial_states]
    assert all(g is not None and g.abs().sum() > 0 for g in grads)

    b.zero_grad(set_to_none=True)
    b.freeze_initial_state()
    outs, _ = _run(b, frames)
    sum(o[-1].square().sum() for o in outs).backward()
    assert all(p.grad is None and not p.requires_grad for p in b.initial_states)
    assert b.cells[0].conv_x.weight.grad is not None  # the rest still trains

    frozen = lookup(BOTTLENECKS, "bottleneck", "recurrent")(
        IN_CH, learnable_h0=True, h0_trainable=False
    )
    assert not any(p.requires_grad for p in frozen.initial_states)


def test_learnable_h0_is_used_at_sequence_start():
    b = RecurrentBottleneck(IN_CH, cell="convgru", learnable_h0=True)  # (C, 1, 1), broadcast
    with torch.no_grad():
        b.initial_states[0].copy_(torch.linspace(-1, 1, 8).reshape(8, 1, 1))
    feats = _pyramid()
    out, _ = b(feats)
    expected = b.cells[0](feats[-1], b.initial_states[0].expand(2, 8, 2, 3))
    torch.testing.assert_close(out[-1], expected)


def test_learnable_h0_with_fixed_size_rejects_other_resolution():
    b = RecurrentBottleneck(IN_CH, learnable_h0=True, h0_size=[6, 20])
    with pytest.raises(ValueError, match="h0_size"):
        b(_pyramid())


def test_bad_state_and_config_values_are_named():
    b = RecurrentBottleneck(IN_CH, modification="attention")
    with pytest.raises(ValueError, match="5 tensors"):
        b(_pyramid(), state=(torch.zeros(2, 8, 2, 3),))
    builder = lookup(BOTTLENECKS, "bottleneck", "recurrent")
    with pytest.raises(ConfigError, match="bottleneck_args.cell"):
        builder(IN_CH, cell="lstm")
    with pytest.raises(ConfigError, match="bottleneck_args.num_layers"):
        builder(IN_CH, modification="attention", num_layers=1)
    with pytest.raises(ConfigError, match="bottleneck_args.hidden"):
        builder(IN_CH, hidden=3)
    with pytest.raises(ConfigError, match="bottleneck_args.modification"):
        builder(IN_CH, modification="transformer")
    assert builder(IN_CH, modification="attention").num_layers == 2
    assert builder(IN_CH).num_layers == 1


# ----------------------------------------------------------------------------- in a DepthNet


@pytest.mark.parametrize(
    ("modification", "hidden", "decoder_in"),
    [("none", None, 512), ("fusion", None, 512), ("concat", 16, 32), ("attention", 16, 32)],
)
def test_decoder_accepts_bottleneck_output_and_baseline_weights_preload(
    modification, hidden, decoder_in
):
    from depthstream.config import ModelConfig
    from depthstream.models.depth_net import build_depth_net

    torch.manual_seed(0)
    args = {
        "modification": modification,
        "kernel_size": 1,
        **({} if hidden is None else {"hidden_channels": hidden}),
    }
    model = build_depth_net(
        ModelConfig(encoder="resnet18", bottleneck="recurrent", bottleneck_args=args)
    ).eval()
    assert model.stateful and model.decoder.in_channels == [64, 64, 128, 256, decoder_in]
    # hidden = the encoder's deepest channels: the baseline's weights load as they are
    if hidden is None:
        baseline = build_depth_net(ModelConfig(encoder="resnet18", bottleneck="identity"))
        model.encoder.load_state_dict(baseline.encoder.state_dict())
        model.decoder.load_state_dict(baseline.decoder.state_dict())
    frames = torch.rand(2, 2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    state = None
    with torch.no_grad():
        for t in range(2):
            out = model(frames[:, t], state)
            state = out["state"]
            assert out["depth"].shape == (2, 1, 64, 64)
            assert torch.isfinite(out["depth"]).all()
            assert (out["depth"] >= 0.1 - 1e-6).all() and (out["depth"] <= 100.0 + 1e-3).all()
    assert len(state) == len(model.bottleneck.state_names)


@pytest.mark.parametrize("cell", ["convgru", "convlstm"])
def test_per_layer_widths_shape_the_state_h0_and_decoder_input(cell):
    b = RecurrentBottleneck(
        IN_CH, cell=cell, modification="attention", hidden_channels=[3, 5], learnable_h0=True
    )
    assert b.layer_channels == (3, 5) and b.hidden_channels == 5
    assert b.out_channels[-1] == 10  # H2_t ⊕ u_t, both layer-2 wide
    assert [c.hidden_channels for c in b.cells] == [3, 5]
    assert b.cells[1].conv_x.in_channels == 3  # layer 2 reads layer 1's hidden state
    state = b.initial_state(2, (4, 6))
    shapes = dict(zip(b.state_names, (tuple(s.shape) for s in state), strict=True))
    per_layer = {"h1": 3, "h2": 5, **({"c1": 3, "c2": 5} if cell == "convlstm" else {})}
    for name, c in per_layer.items():
        assert shapes[name] == (2, c, 4, 6)
    assert shapes["past_h1"] == (2, 3, 3, 4, 6) and shapes["past_h2"] == (2, 3, 5, 4, 6)
    cell_states = b.state_names[: len(per_layer)]  # h1, [c1], h2, [c2]
    assert [p.shape[0] for p in b.initial_states] == [per_layer[n] for n in cell_states]
    feats = [torch.rand(2, c, 4, 6) for c in IN_CH]
    out, state = b(feats, None)
    out, state = b(feats, state)
    assert out[-1].shape == (2, 10, 4, 6)
    assert tuple(state[b.state_names.index("past_h1")].shape) == (2, 3, 3, 4, 6)


@pytest.mark.parametrize("bad", [[4], [4, 0], [4, "8"], "8", [True, 4]])
def test_per_layer_widths_are_checked(bad):
    with pytest.raises(ConfigError, match="hidden_channels"):
        RecurrentBottleneck(IN_CH, modification="attention", hidden_channels=bad)
