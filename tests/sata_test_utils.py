"""Helpers shared by the tests (imported by name: tests/ is on pytest's pythonpath)."""

from __future__ import annotations

import numpy as np

from sata.kinematics import SensorKinematics


def random_q(kin: SensorKinematics, n: int, seed: int) -> np.ndarray:
    """(n, J) float64 joint values uniform within the URDF limits (one turn for continuous joints)."""
    lo, hi = (t.double().numpy() for t in kin.joint_limits())
    lo, hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, len(lo)))
