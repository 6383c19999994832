"""Pre- and post-processing of the SaTA policy: LeRobot's default pipelines (rename, batch, device,
normalise; unnormalise, to CPU). The state stays raw (``STATE: IDENTITY`` in the config): the policy needs
joint angles in radians for its forward kinematics and normalises its state token itself.

The dataset's standard deviations are floored at ``config.normalization_std_floor`` first (see the config:
LeRobot's float32 statistics give a joint that never moves a std of 0 to 2e-3 and a mean that is off by a
rounding error, which normalising by std + 1e-8 turns into a large constant target)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from sata.policies.sata.configuration_sata import SataConfig


def floor_std(dataset_stats: dict[str, dict[str, Any]] | None, floor: float) -> dict[str, dict[str, Any]] | None:
    """A copy of ``dataset_stats`` whose every ``std`` is at least ``floor``, and whose ``mean`` is replaced
    by the midpoint of ``min`` and ``max`` where the feature never varies (``max - min < floor``), so that a
    constant normalises to 0. The input is not modified."""
    if dataset_stats is None:
        return None
    out: dict[str, dict[str, Any]] = {}
    for key, stats in dataset_stats.items():
        stats = dict(stats)
        if "std" in stats:
            std = torch.as_tensor(stats["std"], dtype=torch.float32)
            stats["std"] = std.clamp_min(floor)
            if "mean" in stats and "min" in stats and "max" in stats:
                mean = torch.as_tensor(stats["mean"], dtype=torch.float32)
                lo = torch.as_tensor(stats["min"], dtype=torch.float32)
                hi = torch.as_tensor(stats["max"], dtype=torch.float32)
                if lo.shape == mean.shape == hi.shape:
                    stats["mean"] = torch.where(hi - lo < floor, (lo + hi) / 2, mean)
        out[key] = stats
    return out


def make_sata_pre_post_processors(
    config: SataConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]
]:
    stats = floor_std(dataset_stats, config.normalization_std_floor)
    return make_default_pre_post_processors(config, stats, normalizer_device=config.device)
