"""Cheaper dropout on the CPU, for the transformer layers LeRobot's ACT builds.

Why: at the ``cpu`` size, dropout was the largest single cost of a training step (17 % of the update,
docs/benchmarks.md). ``F.dropout`` on a CPU draws one Bernoulli sample per element (``bernoulli_``, about
9 ns an element on this machine, one 32-bit Mersenne-Twister draw each). Here one 64-bit draw gives four
15-bit lanes, so the mask costs about a quarter of the random numbers. The distribution is the same up to
the quantisation of p: an element is dropped with probability ``p_eff = round(p * 2**15) / 2**15`` (0.1 ->
0.100006) and kept ones are scaled by ``1 / (1 - p_eff)``, so the expectation is unchanged exactly. Masks come
from torch's default CPU generator (``torch.manual_seed`` makes a run reproducible), but they are not the
masks ``F.dropout`` would draw: a run with it is a different sample of the same training, not the same bits.

On other devices, in evaluation mode, or at p = 0 these are exactly ``nn.Dropout`` / ``nn.MultiheadAttention``.

- ``fast_dropout(x, p, training)``: the function;
- ``FastDropout``: an ``nn.Dropout`` that uses it;
- ``FastMultiheadAttention``: ``nn.MultiheadAttention`` (same parameters and state dict) whose training forward
  on the CPU computes attention explicitly with ``fast_dropout`` on the attention weights and does not return
  the head-averaged weights (LeRobot's ACT layers take only the output);
- ``use_fast_dropout(module)``: swaps every ``nn.Dropout`` / ``nn.MultiheadAttention`` inside a module for
  these (in place; parameters untouched).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

_LANE_BITS = 15  # random bits per mask element (the low 15 of each 16-bit lane of a 64-bit draw)
_LANE_MAX = 1 << _LANE_BITS


def quantised_p(p: float) -> float:
    """The drop probability actually used for ``p``: a multiple of 2**-15 (0.1 -> 0.100006)."""
    return round(p * _LANE_MAX) / _LANE_MAX


def keep_mask(shape: torch.Size, p: float, device: torch.device | str = "cpu") -> Tensor:
    """A bool mask of ``shape``: each element True (kept) with probability ``1 - quantised_p(p)``."""
    numel = math.prod(shape)
    # torch's random_() on int64 fills [0, 2**63): the low 15 bits of every 16-bit lane are uniform.
    draws = torch.empty((numel + 3) // 4, dtype=torch.int64, device=device).random_()
    lanes = draws.view(torch.int16)  # (4 * ceil(numel / 4),)
    if lanes.numel() != numel:
        lanes = lanes[:numel]
    threshold = round(p * _LANE_MAX)
    return (lanes.bitwise_and(_LANE_MAX - 1) >= threshold).view(shape)


def fast_dropout(x: Tensor, p: float, training: bool = True) -> Tensor:
    """Dropout of ``x`` with the mask of ``keep_mask`` on a CPU; ``F.dropout`` elsewhere or when not training."""
    if not training or p == 0.0 or x.device.type != "cpu":
        return F.dropout(x, p, training)
    if p >= 1.0:
        return x * 0.0
    scale = 1.0 / (1.0 - quantised_p(p))
    mask = keep_mask(x.shape, p, x.device).to(x.dtype).mul_(scale)  # 0 or 1 / (1 - p_eff), no gradient
    return x * mask


class FastDropout(nn.Dropout):
    """``nn.Dropout`` with ``fast_dropout`` (in-place is not supported and is ignored)."""

    def forward(self, x: Tensor) -> Tensor:
        return fast_dropout(x, self.p, self.training)


class FastMultiheadAttention(nn.MultiheadAttention):
    """``nn.MultiheadAttention`` whose CPU training forward drops attention weights with ``fast_dropout``.

    Only the layout LeRobot's ACT uses takes the explicit path: sequence-first inputs (L, B, E), one packed input
    projection, no ``attn_mask``; anything else (and evaluation, other devices, p = 0) is the parent's forward.
    The explicit path returns ``(output, None)``: the attention weights are not averaged (ACT discards them)."""

    def forward(self, query, key, value, key_padding_mask=None, need_weights=True, attn_mask=None,
                average_attn_weights=True, is_causal=False):  # fmt: skip
        explicit = (
            self.training and self.dropout > 0 and query.device.type == "cpu" and attn_mask is None
            and not is_causal and not self.batch_first and self._qkv_same_embed_dim and self.in_proj_bias is not None
            and self.bias_k is None and not self.add_zero_attn and query.dim() == 3
        )  # fmt: skip
        if not explicit:
            return super().forward(query, key, value, key_padding_mask=key_padding_mask, need_weights=need_weights,
                                   attn_mask=attn_mask, average_attn_weights=average_attn_weights,
                                   is_causal=is_causal)  # fmt: skip
        L, B, E = query.shape
        S = key.shape[0]
        H = self.num_heads
        hd = E // H
        w_q, w_k, w_v = self.in_proj_weight.chunk(3)
        b_q, b_k, b_v = self.in_proj_bias.chunk(3)
        q = F.linear(query, w_q, b_q).reshape(L, B * H, hd).transpose(0, 1)  # (B*H, L, hd)
        k = F.linear(key, w_k, b_k).reshape(S, B * H, hd).transpose(0, 1)  # (B*H, S, hd)
        v = F.linear(value, w_v, b_v).reshape(S, B * H, hd).transpose(0, 1)  # (B*H, S, hd)
        logits = torch.bmm(q * (1.0 / math.sqrt(hd)), k.transpose(1, 2))  # (B*H, L, S)
        if key_padding_mask is not None:  # True = ignore that key (as in nn.MultiheadAttention)
            if key_padding_mask.dtype == torch.bool:
                pad = torch.zeros(key_padding_mask.shape, dtype=logits.dtype, device=logits.device)
                pad = pad.masked_fill_(key_padding_mask, float("-inf"))
            else:
                pad = key_padding_mask.to(logits.dtype)
            logits = logits + pad.view(B, 1, 1, S).expand(B, H, 1, S).reshape(B * H, 1, S)  # (B*H, L, S)
        weights = fast_dropout(logits.softmax(dim=-1), self.dropout, True)  # (B*H, L, S)
        out = torch.bmm(weights, v)  # (B*H, L, hd)
        out = out.transpose(0, 1).reshape(L * B, E)  # (L*B, E)
        return self.out_proj(out).view(L, B, E), None


def use_fast_dropout(module: nn.Module) -> nn.Module:
    """Every ``nn.Dropout`` and ``nn.MultiheadAttention`` in ``module`` (itself included) becomes its fast
    subclass, in place: the same object with the same parameters, buffers and state-dict keys."""
    for m in module.modules():
        if type(m) is nn.Dropout:
            m.__class__ = FastDropout
        elif type(m) is nn.MultiheadAttention:
            m.__class__ = FastMultiheadAttention
    return module
