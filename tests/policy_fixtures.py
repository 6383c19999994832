"""Synthetic inputs for the policy tests: LeRobot features and batches of the packaged right hand."""

from __future__ import annotations

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from sata.policies.sata import SataConfig, SataPolicy
from sata.robot import FINGERS, ROBOT_JOINTS

J = len(ROBOT_JOINTS)
TACTILE_KEYS = [f"observation.images.tactile_{f}" for f in FINGERS]
CAMERA = "observation.images.head"
ENV_STATE = "observation.environment_state"
E = 11 + J  # the card_slide task's privileged state width (its part, then the joint velocities)


def features(camera_hw=(32, 32), tactile_hw=(16, 16)) -> dict[str, PolicyFeature]:
    f = {"observation.state": PolicyFeature(FeatureType.STATE, (J,)),
         CAMERA: PolicyFeature(FeatureType.VISUAL, (3, *camera_hw)),
         ENV_STATE: PolicyFeature(FeatureType.ENV, (E,))}  # fmt: skip
    for key in TACTILE_KEYS:
        f[key] = PolicyFeature(FeatureType.VISUAL, (3, *tactile_hw))
    return f


def make_config(method: str = "sata", **overrides) -> SataConfig:
    overrides.setdefault("chunk_size", 8)
    # float32 unless a test asks: the numeric comparisons (golden files, exact rewrites) are float32 references.
    overrides.setdefault("cpu_dtype", "float32")
    overrides.setdefault("n_action_steps", 4)
    overrides.setdefault("input_features", features())
    return SataConfig(
        method=method,
        size="cpu",
        output_features={"action": PolicyFeature(FeatureType.ACTION, (J,))},
        device="cpu",
        **overrides,
    )


def make_policy(method: str = "sata", seed: int = 0, **overrides) -> SataPolicy:
    torch.manual_seed(seed)
    return SataPolicy(make_config(method, **overrides))


def make_batch(config: SataConfig, B: int = 3, seed: int = 0, training: bool = True) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = {"observation.state": (torch.rand(B, J, generator=g) - 0.5) * 0.6,
             CAMERA: torch.randn(B, 3, 32, 32, generator=g), ENV_STATE: torch.randn(B, E, generator=g)}  # fmt: skip
    for key in TACTILE_KEYS:
        batch[key] = torch.randn(B, 3, 16, 16, generator=g)
    if training:
        batch["action"] = torch.randn(B, config.chunk_size, J, generator=g)
        pad = torch.zeros(B, config.chunk_size, dtype=torch.bool)
        pad[0, -2:] = True
        batch["action_is_pad"] = pad
    return batch


def observation(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in batch.items() if k.startswith("observation")}
