"""sata.nn.fast_dropout against independent references: the drop rate against the binomial distribution,
the kept values against 1 / (1 - p), attention against nn.MultiheadAttention and against the attention formula
computed by hand with the same mask, and the policy's training loss against torch's dropout in distribution.
And sata.utils.malloc: a 4 MiB block stops being mmapped (glibc's own counters) once tuned."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
import torch
from torch import nn

from policy_fixtures import make_batch, make_policy
from sata.nn.fast_dropout import FastMultiheadAttention, fast_dropout, keep_mask, quantised_p, use_fast_dropout


def test_quantised_p():
    assert quantised_p(0.1) == 3277 / 32768 and abs(quantised_p(0.1) - 0.1) < 2**-15
    assert quantised_p(0.0) == 0.0 and quantised_p(0.5) == 0.5


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_keep_mask_rate_is_binomial(p):
    torch.manual_seed(0)
    n = 1 << 20
    kept = keep_mask((n,), p).float()
    q = 1 - quantised_p(p)
    assert abs(kept.mean().item() - q) < 5 * math.sqrt(q * (1 - q) / n)  # 5 sigma
    # Neighbouring lanes of one 64-bit draw are independent: the pair rate is the product.
    pairs = (kept[0::2] * kept[1::2]).mean().item()
    assert abs(pairs - q * q) < 5 * math.sqrt(q * q * (1 - q * q) / (n // 2))
    # Odd sizes (not a multiple of 4 lanes) and reproducibility under the global seed.
    torch.manual_seed(3)
    a = keep_mask((7, 5), p)
    torch.manual_seed(3)
    assert a.shape == (7, 5) and torch.equal(a, keep_mask((7, 5), p))


def test_fast_dropout_values_and_gradient():
    torch.manual_seed(0)
    x = torch.randn(64, 33, requires_grad=True)
    y = fast_dropout(x, 0.1, training=True)
    scale = 1 / (1 - quantised_p(0.1))
    kept = y != 0
    torch.testing.assert_close(y[kept], x[kept] * scale, rtol=0, atol=1e-6)
    assert 0 < (~kept).sum() < x.numel()
    y.sum().backward()
    torch.testing.assert_close(x.grad, kept.float() * scale)
    assert torch.equal(fast_dropout(x, 0.1, training=False), x)  # evaluation: identity
    assert torch.equal(fast_dropout(x, 0.0, training=True), x)


def _reference_attention(mha: nn.MultiheadAttention, q, k, v, key_padding_mask, mask):
    """Scaled dot-product attention written out (Vaswani et al.), with the given keep mask on the weights."""
    L, B, E = q.shape
    S, H = k.shape[0], mha.num_heads
    hd = E // H
    wq, wk, wv = mha.in_proj_weight.chunk(3)
    bq, bk, bv = mha.in_proj_bias.chunk(3)
    Q = (q @ wq.T + bq).reshape(L, B, H, hd).permute(1, 2, 0, 3)  # (B, H, L, hd)
    K = (k @ wk.T + bk).reshape(S, B, H, hd).permute(1, 2, 0, 3)  # (B, H, S, hd)
    V = (v @ wv.T + bv).reshape(S, B, H, hd).permute(1, 2, 0, 3)  # (B, H, S, hd)
    logits = Q @ K.transpose(-1, -2) / math.sqrt(hd)  # (B, H, L, S)
    logits = logits.masked_fill(key_padding_mask[:, None, None, :], float("-inf"))
    weights = logits.softmax(-1) * mask.view(B, H, L, S) / (1 - quantised_p(mha.dropout))
    out = (weights @ V).permute(2, 0, 1, 3).reshape(L, B, E)  # (L, B, E)
    return out @ mha.out_proj.weight.T + mha.out_proj.bias


def test_fast_attention_matches_the_formula_and_torch():
    torch.manual_seed(0)
    ref = nn.MultiheadAttention(64, 4, dropout=0.1)
    fast = use_fast_dropout(nn.MultiheadAttention(64, 4, dropout=0.1))
    fast.load_state_dict(ref.state_dict())
    assert isinstance(fast, FastMultiheadAttention) and fast.state_dict().keys() == ref.state_dict().keys()
    q, k = torch.randn(20, 8, 64), torch.randn(39, 8, 64)
    pad = torch.zeros(8, 39, dtype=torch.bool)
    pad[:, -5:] = True
    # Evaluation: the parent's forward, bit for bit.
    ref.eval(), fast.eval()
    assert torch.equal(ref(q, k, k, key_padding_mask=pad)[0], fast(q, k, k, key_padding_mask=pad)[0])
    # Training: the formula with the mask this layer drew (re-drawn from the same seed).
    fast.train()
    torch.manual_seed(5)
    got, weights = fast(q, k, k, key_padding_mask=pad)
    torch.manual_seed(5)
    mask = keep_mask((8 * 4, 20, 39), 0.1)
    assert weights is None
    torch.testing.assert_close(got, _reference_attention(ref, q, k, k, pad, mask.float()), rtol=1e-5, atol=1e-5)
    # Training without drops: torch's own training forward.
    ref.dropout = 0.0
    ref.train()
    with torch.no_grad():
        fast.dropout = 1e-9  # quantised to 0: the explicit path, nothing dropped
        torch.testing.assert_close(fast(q, k, k, key_padding_mask=pad)[0], ref(q, k, k, key_padding_mask=pad)[0],
                                   rtol=1e-5, atol=1e-6)  # fmt: skip


def test_policy_loss_has_the_same_distribution_as_with_torch_dropout():
    """The training loss over 40 dropout draws: the means agree within 4 standard errors."""
    losses = {}
    for fast in (False, True):
        policy = make_policy("sata", seed=0, cpu_fast_dropout=fast, dropout=0.1)
        batch = make_batch(policy.config, B=8)
        policy.train()
        values = []
        with torch.no_grad():
            for seed in range(40):
                torch.manual_seed(100 + seed)
                values.append(policy(batch)[1]["l1_loss"])
        losses[fast] = torch.tensor(values)
    a, b = losses[False], losses[True]
    se = math.sqrt(a.var() / len(a) + b.var() / len(b))
    assert abs(a.mean() - b.mean()) < 4 * se, (a.mean(), b.mean(), se)
    assert a.std() > 0 and b.std() > 0  # dropout acts in both


_MALLOC_PROBE = """
import ctypes, sys
class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]
libc = ctypes.CDLL("libc.so.6"); libc.mallinfo2.restype = Info
libc.malloc.restype = ctypes.c_void_p; libc.malloc.argtypes = [ctypes.c_size_t]
def mmapped_by(n):
    before = libc.mallinfo2().hblkhd; libc.malloc(n); return libc.mallinfo2().hblkhd - before
first = mmapped_by(4 << 20)
from sata.utils.malloc import tune_glibc_malloc
tuned = tune_glibc_malloc()
print(first, tuned, mmapped_by(4 << 20))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
@pytest.mark.parametrize("env", ["1", "0"])
def test_malloc_tuning_stops_mmapping_large_blocks(env):
    probe = subprocess.run([sys.executable, "-c", _MALLOC_PROBE], capture_output=True, text=True,
                           env={**os.environ, "SATA_MALLOC_TUNING": env})  # fmt: skip
    if "mallinfo2" in probe.stderr:
        pytest.skip("glibc without mallinfo2 (< 2.33)")
    first, tuned, after = probe.stdout.split()
    assert int(first) >= 4 << 20  # glibc's default: a 4 MiB block is its own mmap
    if env == "1":
        assert tuned == "True" and int(after) == 0  # from the heap now
    else:
        assert tuned == "False" and int(after) >= 4 << 20
