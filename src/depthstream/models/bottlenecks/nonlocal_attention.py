"""Spatial attention module (non-local block) of the endoscopic paper, and its bottleneck.

Eqs. 3–6 of *Self-supervised neural network-based endoscopic monocular 3D reconstruction*
(Zhang et al. 2023), a non-local block in the sense of Wang et al. 2018 ("Non-local
neural networks"):

* θ, φ, g: 1×1 convolutions of the (max-pooled) input ``X``;
* ``P = ReLU(θ(X)ᵀ φ(X))`` — the dot-product pairwise relation of eq. 4;
* ``A = softmax(P)`` over the key positions (eq. 5's ``σ_softmax``; the paper's ψ is this
  normalisation, it names no other learned operator on the affinity);
* ``S = W(A · g(X))`` — a 1×1 output convolution (eq. 5's outer ϕ), upsampled back to the
  input resolution when the input was pooled;
* ``F = S + X`` — the residual connection of eq. 6.

Choices where the paper is ambiguous (written here, as the design asks):

* the paper computes θ and φ "of the max-pooling": all three embeddings read the input
  max-pooled by ``pool`` (ceil mode, so tiny maps still work), and the result is
  bilinearly upsampled ("we apply convolution and upsampling to the multiplication
  result"). ``pool=1`` gives the plain, full-resolution non-local block;
* the embedding width is ``channels // 2`` (Wang et al.'s bottleneck);
* the output convolution starts at zero (Wang et al. zero-initialise the last BN scale
  for the same reason), so inserting the block into a pretrained network starts as the
  identity.

Written by hand: neither torch nor kornia ships a non-local block.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from depthstream.models.registry import register_bottleneck


class SpatialAttention(nn.Module):
    """Non-local spatial attention with a residual connection (eqs. 3–6).

    Args:
        channels: ``C`` of the input ``(B, C, H, W)``.
        inter_channels: width of the θ, φ, g embeddings (default ``max(C // 2, 1)``).
        pool: max-pooling factor applied before the embeddings (1: none).
        zero_init: start the output convolution at zero (block = identity at init).
    """

    def __init__(
        self,
        channels: int,
        inter_channels: int | None = None,
        pool: int = 2,
        zero_init: bool = True,
    ):
        super().__init__()
        if channels < 1:
            raise ValueError(f"SpatialAttention: channels must be positive, got {channels}.")
        if pool < 1:
            raise ValueError(f"SpatialAttention: pool must be >= 1, got {pool}.")
        inter = inter_channels if inter_channels is not None else max(channels // 2, 1)
        self.channels = channels
        self.inter_channels = inter
        self.pool = pool
        self.theta = nn.Conv2d(channels, inter, 1)
        self.phi = nn.Conv2d(channels, inter, 1)
        self.g = nn.Conv2d(channels, inter, 1)
        self.out = nn.Conv2d(inter, channels, 1)
        if zero_init:
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def _pooled(self, x: Tensor) -> Tensor:
        if self.pool == 1:
            return x
        return F.max_pool2d(x, self.pool, self.pool, ceil_mode=True)

    def attention_map(self, x: Tensor) -> Tensor:
        """The normalised relation ``A = softmax(ReLU(θ(X)ᵀ φ(X)))`` of eqs. 4–5.

        Args:
            x: ``(B, C, H, W)`` input.

        Returns:
            ``(B, N, N)`` with ``N = h·w`` the pooled positions; each row (a query
            position) sums to 1 over the key positions.
        """
        xp = self._pooled(x)
        theta = self.theta(xp).flatten(2)  # (B, C', N)
        phi = self.phi(xp).flatten(2)  # (B, C', N)
        relation = F.relu(theta.transpose(1, 2) @ phi)  # (B, N, N)
        return torch.softmax(relation, dim=-1)

    def forward(self, x: Tensor) -> Tensor:
        """``F = X + up(W(A · g(X)))`` (eqs. 3–6).

        Args:
            x: ``(B, C, H, W)``.

        Returns:
            ``(B, C, H, W)``.
        """
        if x.shape[1] != self.channels:
            raise ValueError(
                f"SpatialAttention expects {self.channels} channels, got {x.shape[1]}."
            )
        xp = self._pooled(x)
        b, _, h, w = xp.shape
        attn = self.attention_map(x)  # (B, N, N)
        values = self.g(xp).flatten(2)  # (B, C', N)
        z = (values @ attn.transpose(1, 2)).reshape(b, self.inter_channels, h, w)  # eq. 3
        s = self.out(z)  # eq. 5
        if (h, w) != tuple(x.shape[-2:]):
            s = F.interpolate(s, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return x + s  # eq. 6


class NonLocalBottleneck(nn.Module):
    """Applies :class:`SpatialAttention` to chosen levels of a feature pyramid; stateless.

    Args:
        in_channels: channels of each pyramid level (finest first).
        levels: indices of the levels to attend over (negative counts from the coarsest);
            default the coarsest level only.
        inter_channels, pool: passed to every :class:`SpatialAttention`.
    """

    stateful = False

    def __init__(
        self,
        in_channels: list[int],
        levels: list[int] | tuple[int, ...] = (-1,),
        inter_channels: int | None = None,
        pool: int = 1,
    ):
        super().__init__()
        n = len(in_channels)
        resolved = []
        for level in levels:
            if not -n <= int(level) < n:
                raise ValueError(
                    f"nonlocal bottleneck: level {level} is outside the {n}-level pyramid."
                )
            resolved.append(int(level) % n)
        self.levels = sorted(set(resolved))
        self.out_channels = list(in_channels)
        self.blocks = nn.ModuleDict(
            {
                str(i): SpatialAttention(in_channels[i], inter_channels=inter_channels, pool=pool)
                for i in self.levels
            }
        )

    def forward(self, features: list[Tensor], state: Any = None) -> tuple[list[Tensor], Any]:
        """Attention on the selected levels; other levels pass unchanged. State is ``None``."""
        out = list(features)
        for i in self.levels:
            out[i] = self.blocks[str(i)](out[i])
        return out, None


@register_bottleneck("nonlocal")
def nonlocal_attention(
    in_channels: list[int],
    levels: list[int] | tuple[int, ...] = (-1,),
    inter_channels: int | None = None,
    pool: int = 1,
) -> NonLocalBottleneck:
    """Builder for :class:`NonLocalBottleneck` (``model.bottleneck: nonlocal``)."""
    return NonLocalBottleneck(in_channels, levels=levels, inter_channels=inter_channels, pool=pool)
