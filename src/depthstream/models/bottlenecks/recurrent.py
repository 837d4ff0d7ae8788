"""Recurrent bottlenecks: ConvGRU / ConvLSTM between encoder and decoder (online recurrent depth).

Maslov & Makarov, "Online supervised attention-based recurrent depth estimation from
monocular video" (PeerJ Computer Science 6:e317, 2020):

* :class:`ConvLSTMCell` — eq. 3, the cell of Zhang et al. 2019 (no peephole terms);
* :class:`ConvGRUCell` — eq. 4, the cell of Ballas et al. 2015;
* :class:`RecurrentBottleneck` (registered as ``"recurrent"``) — eqs. 6-7: the deepest
  encoder feature ``Z_t`` goes through one or two recurrent layers and the hidden state
  replaces it at the decoder input, optionally combined with past hidden states
  (modifications 1-3, eqs. 8-12, in :mod:`.temporal`).

Skip connections (the paper's Figure 3 pipeline): only the deepest level
``features[-1]`` goes through the recurrent block; the finer encoder levels are returned
unchanged and reach the decoder as its U-Net skip connections.

Hand-written because torch has no convolutional recurrent cells (``nn.GRUCell`` /
``nn.LSTMCell`` are fully connected), and neither torchvision nor kornia provides one.

The recurrent state is an explicit flat tuple of tensors (so an ONNX graph can take it as
inputs and return it as outputs), in this fixed order (see
:attr:`RecurrentBottleneck.state_names`)::

    h1, [c1], [h2, [c2]], [past_h1, past_h2, past_valid]

``h_l`` / ``c_l`` ``(B, C, h, w)`` are the hidden / cell states of layer ``l`` (``c`` only
for ConvLSTM, layer 2 only when ``num_layers == 2``); the last three exist only for the
attention modification: ``past_h1``, ``past_h2`` ``(B, k, C, h, w)`` hold the layer-1 /
layer-2 hidden states of the ``k`` previous frames (slot ``s-1`` = frame ``t-s``), and
``past_valid`` ``(B, k)`` is 1 where the slot holds a real frame. ``state=None`` means
"start of a sequence" and uses :meth:`RecurrentBottleneck.initial_state`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from depthstream.config import ConfigError
from depthstream.models.bottlenecks.temporal import (
    TemporalFusion,
    attend,
    concat_previous,
    push_history,
)
from depthstream.models.registry import register_bottleneck

ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {"tanh": torch.tanh, "elu": F.elu}
CELLS = ("convgru", "convlstm")
MODIFICATIONS = ("none", "concat", "fusion", "attention")


class GateWeights(NamedTuple):
    """Views into one gate's parameters: ``W_x* (C, C_in, k, k)``, ``W_h* (C, C, k, k)``, ``b* (C,)``.

    They share storage with the cell's convolutions, so writing into them under
    ``torch.no_grad()`` sets that gate's weights.
    """

    w_x: Tensor
    w_h: Tensor
    b: Tensor


def _activation(name: str) -> Callable[[Tensor], Tensor]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {name!r}.")
    return ACTIVATIONS[name]


def _check_kernel(kernel_size: int) -> None:
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(
            f"kernel_size must be a positive odd integer (keeps the feature size), got {kernel_size}."
        )


class _GatedConvCell(nn.Module):
    """What the ConvGRU and ConvLSTM cells share: sizes, activation, the fused input
    convolution ``conv_x`` (one block of rows per gate, holding the biases), the hidden one
    ``conv_h`` (``hidden_gates`` blocks, no bias) and the rows of a gate.

    Args:
        input_channels, hidden_channels: channels of ``X_t`` and of ``H_t``.
        kernel_size: odd size of every convolution (keeps the feature size).
        activation: ``"tanh"`` or ``"elu"`` (see each cell).
    """

    gates: tuple[str, ...] = ()
    label = ""
    hidden_gates = 0  # blocks of rows of conv_h

    def __init__(
        self,
        input_channels: int,
        hidden_channels: int,
        kernel_size: int = 3,
        activation: str = "tanh",
    ):
        super().__init__()
        _check_kernel(kernel_size)
        self.input_channels = input_channels
        self.hidden_channels = hidden_channels
        self.activation = activation
        self._act = _activation(activation)
        pad = kernel_size // 2
        self.conv_x = nn.Conv2d(input_channels, len(self.gates) * hidden_channels, kernel_size, padding=pad)
        self.conv_h = nn.Conv2d(
            hidden_channels, self.hidden_gates * hidden_channels, kernel_size, padding=pad, bias=False
        )

    def _rows(self, name: str) -> slice:
        """The output channels of gate ``name`` in ``conv_x`` (and ``conv_h``)."""
        if name not in self.gates:
            raise ValueError(f"{self.label} gate must be one of {', '.join(self.gates)}, got {name!r}.")
        c = self.hidden_channels
        i = self.gates.index(name)
        return slice(i * c, (i + 1) * c)


class ConvGRUCell(_GatedConvCell):
    """Convolutional GRU cell, eq. 4 (Ballas et al. 2015)::

        z_t = sigmoid(W_xz * X_t + W_hz * H_{t-1} + b_z)
        r_t = sigmoid(W_xr * X_t + W_hr * H_{t-1} + b_r)
        h~_t = act(W_x * X_t + W_h * (r_t o H_{t-1}) + b_h)      act = tanh | elu
        H_t = (1 - z_t) o H_{t-1} + z_t o h~_t

    The input convolutions of the three gates are one ``Conv2d`` (``conv_x``, output
    channels ordered z, r, h, holding the biases), the hidden convolutions of z and r
    another (``conv_h``), and ``W_h`` a third (``conv_hc``, it acts on ``r o H``). Use
    :meth:`gate` to address one gate's weights.
    """

    gates = ("z", "r", "h")
    label = "ConvGRU"
    hidden_gates = 2  # z, r; the candidate's W_h acts on r o H (conv_hc)
    num_states = 1

    def __init__(
        self, input_channels: int, hidden_channels: int, kernel_size: int = 3, activation: str = "tanh"
    ):
        super().__init__(input_channels, hidden_channels, kernel_size, activation)
        self.conv_hc = nn.Conv2d(
            hidden_channels, hidden_channels, kernel_size, padding=kernel_size // 2, bias=False
        )

    def gate(self, name: str) -> GateWeights:
        """``(W_x, W_h, b)`` of gate ``name`` in ``{"z", "r", "h"}`` (``"h"`` = the candidate h~) as views."""
        rows = self._rows(name)
        w_h = self.conv_hc.weight if name == "h" else self.conv_h.weight[rows]
        return GateWeights(self.conv_x.weight[rows], w_h, self.conv_x.bias[rows])

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        """One step of eq. 4: ``X_t (B, C_in, h, w)``, ``H_{t-1} (B, C, h, w)`` -> ``H_t (B, C, h, w)``."""
        xz, xr, xh = self.conv_x(x).chunk(3, dim=1)
        hz, hr = self.conv_h(h).chunk(2, dim=1)
        z = torch.sigmoid(xz + hz)
        r = torch.sigmoid(xr + hr)
        candidate = self._act(xh + self.conv_hc(r * h))
        return (1 - z) * h + z * candidate

    def step(self, x: Tensor, state: Sequence[Tensor]) -> tuple[Tensor]:
        """Uniform interface used by :class:`RecurrentBottleneck`: ``(H_{t-1},) -> (H_t,)``."""
        return (self(x, state[0]),)


class ConvLSTMCell(_GatedConvCell):
    """Convolutional LSTM cell, eq. 3 (the cell of Zhang et al. 2019, no peephole terms)::

        f_t = sigmoid(W_xf * X_t + W_hf * H_{t-1} + b_f)
        i_t = sigmoid(W_xi * X_t + W_hi * H_{t-1} + b_i)
        o_t = sigmoid(W_xo * X_t + W_ho * H_{t-1} + b_o)
        C~_t = act(W_xc * X_t + W_hc * H_{t-1} + b_c)
        C_t = f_t o C_{t-1} + i_t o C~_t
        H_t = o_t o act(C_t)

    ``act`` is tanh by default. With ``activation="elu"`` ELU replaces *both* tanh of eq. 3
    (the paper only tried ELU in the ConvGRU; replacing only the candidate would keep
    ``H_t`` bounded by 1, which defeats the paper's reason for ELU: matching the scale of
    the encoder output). The input convolutions of the four gates are one ``Conv2d``
    (``conv_x``, channels ordered f, i, o, c, holding the biases) and the hidden ones
    another (``conv_h``); use :meth:`gate` to address one gate's weights.
    """

    gates = ("f", "i", "o", "c")
    label = "ConvLSTM"
    hidden_gates = 4
    num_states = 2

    def gate(self, name: str) -> GateWeights:
        """``(W_x, W_h, b)`` of gate ``name`` in ``{"f", "i", "o", "c"}`` (``"c"`` = the candidate C~) as views."""
        rows = self._rows(name)
        return GateWeights(
            self.conv_x.weight[rows], self.conv_h.weight[rows], self.conv_x.bias[rows]
        )

    def forward(self, x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        """One step of eq. 3: ``X_t (B, C_in, h, w)``, ``H_{t-1}``, ``C_{t-1} (B, C, h, w)`` -> ``(H_t, C_t)``."""
        f, i, o, g = (self.conv_x(x) + self.conv_h(h)).chunk(4, dim=1)
        c_new = torch.sigmoid(f) * c + torch.sigmoid(i) * self._act(g)
        h_new = torch.sigmoid(o) * self._act(c_new)
        return h_new, c_new

    def step(self, x: Tensor, state: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        """Uniform interface used by :class:`RecurrentBottleneck`: ``(H_{t-1}, C_{t-1}) -> (H_t, C_t)``."""
        return self(x, state[0], state[1])


def _arg_error(name: str, message: str) -> ConfigError:
    return ConfigError(f"config field 'model.bottleneck_args.{name}' {message}")


def _checked_arguments(
    in_channels: list[int],
    cell: str,
    num_layers: int | None,
    hidden_channels: int | Sequence[int] | None,
    kernel_size: int,
    activation: str,
    modification: str,
    attention_k: int,
    learnable_h0: bool,
    h0_size: list[int] | None,
) -> tuple[int, list[int]]:
    """Check :class:`RecurrentBottleneck`'s arguments (one :class:`ConfigError` sentence naming
    the ``model.bottleneck_args`` field) and resolve the defaults.

    Returns:
        ``(num_layers, widths)``: 2 layers for attention, else 1 unless given; one hidden
        width per layer (default: the deepest encoder level's channels).
    """
    if not in_channels:
        raise ValueError("in_channels must list the encoder's channels per level.")
    if cell not in CELLS:
        raise _arg_error("cell", f"is {cell!r}; choose one of {', '.join(CELLS)}.")
    if modification not in MODIFICATIONS:
        raise _arg_error(
            "modification", f"is {modification!r}; choose one of {', '.join(MODIFICATIONS)}."
        )
    if activation not in ACTIVATIONS:
        raise _arg_error(
            "activation", f"is {activation!r}; choose one of {', '.join(ACTIVATIONS)}."
        )
    if not isinstance(kernel_size, int) or kernel_size < 1 or kernel_size % 2 == 0:
        raise _arg_error("kernel_size", f"must be a positive odd integer, got {kernel_size!r}.")
    if num_layers is None:
        num_layers = 2 if modification == "attention" else 1
    if num_layers not in (1, 2):
        raise _arg_error("num_layers", f"must be 1 or 2, got {num_layers!r}.")
    if modification == "attention" and num_layers != 2:
        raise _arg_error(
            "num_layers", "must be 2 for modification 'attention' (eqs. 9-12 use two layers)."
        )
    if not isinstance(attention_k, int) or attention_k < 1:
        raise _arg_error("attention_k", f"must be a positive integer, got {attention_k!r}.")
    if hidden_channels is None:
        hidden_channels = in_channels[-1]
    widths = (
        [hidden_channels] * num_layers
        if isinstance(hidden_channels, int)
        else list(hidden_channels)
    )
    if len(widths) != num_layers or any(
        not isinstance(c, int) or isinstance(c, bool) or c < 1 for c in widths
    ):
        raise _arg_error(
            "hidden_channels",
            f"must be a positive integer or a list of {num_layers} (one per layer), "
            f"got {hidden_channels!r}.",
        )
    if h0_size is not None:
        if not learnable_h0:
            raise _arg_error("h0_size", "is only used with learnable_h0: true.")
        if len(h0_size) != 2 or any(not isinstance(s, int) or s < 1 for s in h0_size):
            raise _arg_error(
                "h0_size", f"must be [height, width] of the deepest feature, got {h0_size!r}."
            )
    return num_layers, widths


def _state_names(cell: str, num_layers: int, modification: str) -> tuple[str, ...]:
    """Names of the state tensors: ``h<l>`` (and ``c<l>`` for ConvLSTM) per layer, then
    ``past_h1``, ``past_h2``, ``past_valid`` for the attention's memory."""
    names: list[str] = []
    for layer in range(1, num_layers + 1):
        names.append(f"h{layer}")
        if cell == "convlstm":
            names.append(f"c{layer}")
    if modification == "attention":
        names += ["past_h1", "past_h2", "past_valid"]
    return tuple(names)


class RecurrentBottleneck(nn.Module):
    """ConvGRU / ConvLSTM on the deepest encoder level, eqs. 6-7, with the paper's modifications 1-3.

    ``features[-1]`` (``Z_t``, ``(B, C_in, h, w)``) goes through ``num_layers`` recurrent
    layers; what replaces it at the decoder input depends on ``modification``:

    * ``"none"``: ``H_t`` of the last layer (eqs. 6-7), ``C`` channels;
    * ``"concat"`` (mod. 1, eq. 8): ``H_t ⊕ H_{t-1}``, ``2C``;
    * ``"fusion"`` (mod. 2, eq. 8): ``1x1 conv(H_t ⊕ H_{t-1})``, ``C``;
    * ``"attention"`` (mod. 3, eqs. 9-12, two layers): ``H2_t ⊕ u_t``, ``2C``;

    ``C`` is the last layer's width. ``hidden_channels`` is one width for every layer or a
    list with one per layer, e.g. ``[128, 256]``: a narrower attention layer 1 (it only feeds
    layer 2 and the alignment scores of eq. 10); the Table 1 configs use 256 for both.

    For concat / fusion ``H_{t-1}`` is the last layer's hidden state carried in the state,
    i.e. the initial state ``h0`` at the first frame. For attention, the first frames have
    fewer than ``k`` past states (masked slots) and the first frame has none (``u_t = H2_t``);
    see :func:`.temporal.attention_weights` for how zero / negative scores are handled.

    Initial state (training strategy, after Vaishakh et al. 2020): zeros by default; with
    ``learnable_h0`` every initial state tensor (``h`` and, for ConvLSTM, ``c`` of each
    layer) is an ``nn.Parameter`` initialised at zero: stage 1 trains it
    (``h0_trainable=True``), stage 2 freezes it (``h0_trainable=False`` or
    :meth:`freeze_initial_state`) and uses it at the start of every sequence. Its shape is
    ``(C, 1, 1)`` broadcast over every position when ``h0_size`` is None (works at any
    resolution), else ``(C, h0_size[0], h0_size[1])`` (e.g. ``[6, 20]`` at 192x640), which
    then requires the deepest feature to have that size.

    ``residual`` (a departure from eqs. 7 and 12, which feed the output above to the decoder
    directly; off by default): the decoder gets ``Z_t + P(output)`` with ``P`` a 1x1
    convolution to ``C_in`` channels initialised at zero, so a network preloaded from the
    per-frame baseline ("+ weights") starts *as* the baseline and the recurrent block's
    contribution is learnt from there.
    """

    stateful = True

    def __init__(
        self,
        in_channels: list[int],
        cell: str = "convgru",
        num_layers: int | None = None,
        hidden_channels: int | Sequence[int] | None = None,
        kernel_size: int = 3,
        activation: str = "tanh",
        modification: str = "none",
        attention_k: int = 3,
        learnable_h0: bool = False,
        h0_size: list[int] | None = None,
        h0_trainable: bool = True,
        residual: bool = False,
    ):
        super().__init__()
        num_layers, widths = _checked_arguments(
            in_channels,
            cell,
            num_layers,
            hidden_channels,
            kernel_size,
            activation,
            modification,
            attention_k,
            learnable_h0,
            h0_size,
        )

        cell_cls = ConvGRUCell if cell == "convgru" else ConvLSTMCell
        self.cell_type = cell
        self.modification = modification
        self.attention_k = attention_k
        self.layer_channels: tuple[int, ...] = tuple(widths)
        hidden = widths[-1]  # the last layer's, what the decoder sees
        self.hidden_channels = hidden
        inputs = [in_channels[-1], *widths[:-1]]
        self.cells = nn.ModuleList(
            [
                cell_cls(c_in, c, kernel_size, activation)
                for c_in, c in zip(inputs, widths, strict=True)
            ]
        )
        self.fusion = TemporalFusion(hidden) if modification == "fusion" else None
        deepest = 2 * hidden if modification in ("concat", "attention") else hidden
        # residual (not in the paper): Z_t + a zero-initialised 1x1 conv of the output above
        self.residual = nn.Conv2d(deepest, in_channels[-1], kernel_size=1) if residual else None
        if self.residual is not None:
            nn.init.zeros_(self.residual.weight)
            nn.init.zeros_(self.residual.bias)
            deepest = in_channels[-1]
        self.out_channels = list(in_channels[:-1]) + [deepest]

        self._num_cell_states = num_layers * (2 if cell == "convlstm" else 1)
        self.state_names: tuple[str, ...] = _state_names(cell, num_layers, modification)

        self.h0_size = None if h0_size is None else (int(h0_size[0]), int(h0_size[1]))
        if learnable_h0:
            spatial = (1, 1) if self.h0_size is None else self.h0_size
            self.initial_states: nn.ParameterList | None = nn.ParameterList(
                [
                    nn.Parameter(torch.zeros(c, *spatial), requires_grad=h0_trainable)
                    for c in self._cell_state_channels()
                ]
            )
        else:
            self.initial_states = None

    @property
    def num_layers(self) -> int:
        return len(self.cells)

    def _cell_state_channels(self) -> list[int]:
        """Channels of each cell-state tensor in :attr:`state_names` order (``h`` and ``c`` of a layer share its width)."""
        per_layer = 2 if self.cell_type == "convlstm" else 1
        return [c for c in self.layer_channels for _ in range(per_layer)]

    def freeze_initial_state(self) -> None:
        """Training stage 2: stop training the learnt initial state (it stays in use at every sequence start)."""
        if self.initial_states is not None:
            for p in self.initial_states:
                p.requires_grad_(False)

    def initial_state(
        self,
        batch: int,
        size: tuple[int, int],
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> tuple[Tensor, ...]:
        """The state at the start of a sequence, in :attr:`state_names` order.

        Cell states are zeros or the learnt ``h0`` parameters (broadcast to
        ``(batch, C, h, w)``); attention histories are zeros with every slot invalid.

        Args:
            batch: batch size ``B``.
            size: ``(h, w)`` of the deepest encoder feature.
        """
        h, w = int(size[0]), int(size[1])
        if dtype is None:
            dtype = torch.get_default_dtype()
        if self.initial_states is None:
            cell_states = [
                torch.zeros(batch, c, h, w, device=device, dtype=dtype)
                for c in self._cell_state_channels()
            ]
        else:
            if self.h0_size is not None and self.h0_size != (h, w):
                raise ValueError(
                    f"the learnt initial state has spatial size {list(self.h0_size)} (model.bottleneck_args.h0_size) "
                    f"but the deepest feature is {[h, w]}; run at the training resolution."
                )
            cell_states = [
                p.to(device=device, dtype=dtype).expand(batch, p.shape[0], h, w)
                for p in self.initial_states
            ]
        state = list(cell_states)
        if self.modification == "attention":
            k = self.attention_k
            c1, c2 = self.layer_channels
            state.append(torch.zeros(batch, k, c1, h, w, device=device, dtype=dtype))
            state.append(torch.zeros(batch, k, c2, h, w, device=device, dtype=dtype))
            state.append(torch.zeros(batch, k, device=device, dtype=dtype))
        return tuple(state)

    def forward(
        self, features: list[Tensor], state: Sequence[Tensor] | None = None
    ) -> tuple[list[Tensor], tuple[Tensor, ...]]:
        """One frame: ``features`` (finest first, deepest ``(B, C_in, h, w)``) -> (features, new state).

        Levels ``0 .. L-2`` are returned unchanged (skip connections); the deepest becomes
        ``(B, out_channels[-1], h, w)`` as described in the class docstring.
        """
        z = features[-1]
        if state is None:
            state = self.initial_state(z.shape[0], (z.shape[-2], z.shape[-1]), z.device, z.dtype)
        elif len(state) != len(self.state_names):
            raise ValueError(
                f"recurrent state must be a tuple of {len(self.state_names)} tensors "
                f"({', '.join(self.state_names)}), got {len(state)}."
            )
        new_state: list[Tensor] = []
        hidden: list[Tensor] = []
        x = z
        i = 0
        for cell in self.cells:
            layer_state = cell.step(x, state[i : i + cell.num_states])
            i += cell.num_states
            new_state.extend(layer_state)
            x = layer_state[0]
            hidden.append(x)
        h_prev = state[i - self.cells[-1].num_states]  # the last layer's H_{t-1}

        if self.modification == "none":
            out = x
        elif self.modification == "concat":
            out = concat_previous(x, h_prev)
        elif self.modification == "fusion":
            assert self.fusion is not None
            out = self.fusion(x, h_prev)
        else:
            past_h1, past_h2, valid = state[i], state[i + 1], state[i + 2]
            h1, h2 = hidden
            u = attend(h1, h2, past_h1, past_h2, valid)
            out = torch.cat([h2, u], dim=1)  # eq. 12
            new_state += [
                push_history(past_h1, h1),
                push_history(past_h2, h2),
                push_history(valid, torch.ones_like(valid[:, 0])),
            ]
        if self.residual is not None:
            out = z + self.residual(out)
        return list(features[:-1]) + [out], tuple(new_state)


@register_bottleneck("recurrent")
def recurrent(in_channels: list[int], **args: Any) -> RecurrentBottleneck:
    """Builder for :class:`RecurrentBottleneck` (``model.bottleneck: recurrent``; args from ``model.bottleneck_args``)."""
    import inspect

    allowed = set(inspect.signature(RecurrentBottleneck.__init__).parameters) - {
        "self",
        "in_channels",
    }
    unknown = sorted(set(args) - allowed)
    if unknown:
        raise _arg_error(
            unknown[0],
            f"is not a recurrent bottleneck option; valid: {', '.join(sorted(allowed))}.",
        )
    return RecurrentBottleneck(in_channels, **args)


def initial_state(model: nn.Module, batch: int, height: int, width: int) -> tuple[Tensor, ...]:
    """The start-of-sequence state of a depth network for ``(batch, 3, height, width)`` images.

    ``()`` for a stateless model. For a stateful one the deepest feature size is measured
    with one forward of ``model.encoder`` on zeros (in eval mode, so no batch-norm
    statistics move), then :meth:`RecurrentBottleneck.initial_state` is used; device and
    dtype follow the model's parameters.
    """
    bottleneck = getattr(model, "bottleneck", None)
    if bottleneck is None or not getattr(bottleneck, "stateful", False):
        return ()
    param = next(model.parameters())
    encoder = model.encoder
    was_training = encoder.training
    encoder.eval()
    try:
        with torch.no_grad():
            feats = encoder(
                torch.zeros(1, 3, height, width, device=param.device, dtype=param.dtype)
            )
    finally:
        encoder.train(was_training)
    deepest = feats[-1]
    return bottleneck.initial_state(
        batch, (deepest.shape[-2], deepest.shape[-1]), param.device, param.dtype
    )
