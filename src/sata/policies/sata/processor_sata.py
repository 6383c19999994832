"""Pre- and post-processing of the SaTA policy: LeRobot's default pipelines (rename, batch, device,
normalise; unnormalise, to CPU). The state stays raw (``STATE: IDENTITY`` in the config): the policy needs
joint angles in radians for its forward kinematics and normalises its state token itself."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from sata.policies.sata.configuration_sata import SataConfig


def make_sata_pre_post_processors(
    config: SataConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]
]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
