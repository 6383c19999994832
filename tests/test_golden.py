"""Seeded regression numbers of the SaTA policy (regenerate: `.venv/bin/python tests/golden_sata.py --write`)."""

from __future__ import annotations

import torch
from safetensors.torch import load_file

from golden_sata import GOLDEN, compute


def test_loss_gradient_norm_and_actions_match_the_golden_file():
    expected = load_file(str(GOLDEN))
    got = compute()
    for key in ("loss", "grad_norm", "actions"):
        torch.testing.assert_close(got[key], expected[key], rtol=1e-4, atol=1e-5, msg=f"{key} drifted")
