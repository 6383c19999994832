"""Shared fixtures."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering, before anything imports mujoco

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    # Tests are small; one thread avoids oversubscribing CI's two cores.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
