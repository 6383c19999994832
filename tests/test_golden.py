"""Seeded regression numbers of the SaTA policy (regenerate: `.venv/bin/python tests/golden_sata.py --write`)."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file

from golden_sata import GOLDEN, GOLDEN_FAST_DROPOUT, compute


@pytest.mark.parametrize("fast_dropout", [False, True])
def test_loss_gradient_norm_and_actions_match_the_golden_file(fast_dropout):
    expected = load_file(str(GOLDEN_FAST_DROPOUT if fast_dropout else GOLDEN))
    got = compute(fast_dropout)
    for key in ("loss", "grad_norm", "actions"):
        torch.testing.assert_close(got[key], expected[key], rtol=1e-4, atol=1e-5, msg=f"{key} drifted")
