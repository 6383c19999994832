"""``sata bench policy``: parameters, training step time and inference latency of every method preset, and of
stock LeRobot ACT configured to the same width and cameras.

Targets: ``sata`` costs at most 1.05x ``tactile_flat`` per training step; ``vision_only`` is within 10% of stock
ACT at equal size (compared with the same ResNet18 backbone, the only one ACT has).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from sata.bench.timing import environment, time_ms
from sata.policies.sata import METHODS, SIZES, SataConfig, SataPolicy
from sata.robot import robot_names

# Inputs per size preset: (cameras, camera H x W, tactile sensors, tactile H x W).
INPUTS = {
    "cpu": {"cameras": ["head", "wrist"], "camera_hw": (64, 64), "bimanual": False, "tactile_hw": (16, 16)},
    # The paper's platform: 3 cameras, ten 320x240 tactile images (two hands).
    "paper": {"cameras": ["head", "wrist_left", "wrist_right"], "camera_hw": (240, 320), "bimanual": True,
              "tactile_hw": (240, 320)},
}  # fmt: skip


def _features(size: str) -> tuple[dict[str, PolicyFeature], dict[str, PolicyFeature], dict]:
    spec = INPUTS[size]
    if spec["bimanual"]:
        names, urdf = robot_names("bimanual"), "sata:bimanual"
    else:
        names, urdf = robot_names("right"), "sata:right"
    joints = names.joints
    tactile = [s.removesuffix("_tactile") for s in names.sensors]  # image key tactile_<name> -> link <name>_tactile
    J = len(joints)
    inputs = {"observation.state": PolicyFeature(FeatureType.STATE, (J,))}
    for cam in spec["cameras"]:
        inputs[f"observation.images.{cam}"] = PolicyFeature(FeatureType.VISUAL, (3, *spec["camera_hw"]))
    for t in tactile:
        inputs[f"observation.images.tactile_{t}"] = PolicyFeature(FeatureType.VISUAL, (3, *spec["tactile_hw"]))
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (J,))}
    return inputs, outputs, {"urdf": urdf}


def _batch(inputs: dict[str, PolicyFeature], chunk: int, action_dim: int, B: int, device: str) -> dict:
    g = torch.Generator().manual_seed(0)
    batch = {k: (torch.rand(B, *ft.shape, generator=g) - 0.5) * (0.6 if ft.type is FeatureType.STATE else 2.0)
             for k, ft in inputs.items()}  # fmt: skip
    batch["action"] = torch.randn(B, chunk, action_dim, generator=g)
    batch["action_is_pad"] = torch.zeros(B, chunk, dtype=torch.bool)
    return {k: v.to(device) for k, v in batch.items()}


def _measure(policy, inputs, chunk, action_dim, batch_size, device, train_repeats) -> dict:
    policy.to(device)
    params = sum(p.numel() for p in policy.parameters())
    opt = torch.optim.Adam(policy.parameters(), lr=1e-4)
    batch = _batch(inputs, chunk, action_dim, batch_size, device)

    def train_step():
        policy.train()
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    train = time_ms(train_step, warmup=2, min_repeats=train_repeats, max_repeats=train_repeats, budget_s=0)
    obs = {k: v[:1] for k, v in _batch(inputs, chunk, action_dim, 1, device).items() if k.startswith("observation")}

    def infer():
        policy.predict_action_chunk(obs)
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    policy.eval()
    inference = time_ms(infer, warmup=3, min_repeats=20, max_repeats=50, budget_s=5.0)
    return {"params": params, "train_step_ms": train["ms_median"], "infer_ms": inference["ms_median"]}


def _stock_act(inputs, outputs, cfg: SataConfig, device: str):
    """LeRobot's own ACT with the same width, layers, chunk and cameras (and no tactile images)."""
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    cameras = {k: v for k, v in inputs.items() if k == "observation.state" or not k.startswith(cfg.tactile_key_prefix)}
    act_cfg = ACTConfig(
        input_features=cameras, output_features=outputs, device=device, pretrained_backbone_weights=None,
        dim_model=cfg.dim_model, n_heads=cfg.n_heads, dim_feedforward=cfg.dim_feedforward,
        n_encoder_layers=cfg.n_encoder_layers, n_decoder_layers=cfg.n_decoder_layers,
        n_vae_encoder_layers=cfg.n_vae_encoder_layers, chunk_size=cfg.chunk_size, n_action_steps=cfg.n_action_steps,
        dropout=cfg.dropout,
    )  # fmt: skip
    return ACTPolicy(act_cfg)


def run(size: str = "cpu", methods: Sequence[str] = tuple(METHODS), batch_size: int = 64, device: str = "cpu",
        train_repeats: int = 5, compare_act: bool = True) -> dict:  # fmt: skip
    if size not in SIZES:
        raise ValueError(f"unknown size preset {size!r}; known: {', '.join(SIZES)}")
    inputs, outputs, extra = _features(size)
    A = outputs["action"].shape[0]
    rows = []

    def config(method: str, **overrides) -> SataConfig:
        return SataConfig(method=method, size=size, input_features=dict(inputs), output_features=dict(outputs),
                          device=device, **extra, **overrides)  # fmt: skip

    for method in methods:
        torch.manual_seed(0)
        cfg = config(method)
        row = _measure(SataPolicy(cfg), inputs, cfg.chunk_size, A, batch_size, device, train_repeats)
        rows.append({"method": method, **row})
        print(f"  {method}: {row}", flush=True)
    if compare_act:
        # Equal size: our vision_only with ACT's ResNet18 backbone, next to ACT itself.
        torch.manual_seed(0)
        cfg = config("vision_only", backbone="resnet18")
        row = _measure(SataPolicy(cfg), inputs, cfg.chunk_size, A, batch_size, device, train_repeats)
        rows.append({"method": "vision_only[resnet18]", **row})
        print(f"  vision_only[resnet18]: {row}", flush=True)
        torch.manual_seed(0)
        row = _measure(
            _stock_act(inputs, outputs, cfg, device), inputs, cfg.chunk_size, A, batch_size, device, train_repeats
        )
        rows.append({"method": "lerobot_act[resnet18]", **row})
        print(f"  lerobot_act[resnet18]: {row}", flush=True)
    by = {r["method"]: r for r in rows}
    ratios = {}
    if "sata" in by and "tactile_flat" in by:
        ratios["sata_over_tactile_flat_train"] = by["sata"]["train_step_ms"] / by["tactile_flat"]["train_step_ms"]
    if compare_act:
        ratios["vision_only_over_act_train"] = (
            by["vision_only[resnet18]"]["train_step_ms"] / by["lerobot_act[resnet18]"]["train_step_ms"]
        )
        ratios["vision_only_over_act_infer"] = (
            by["vision_only[resnet18]"]["infer_ms"] / by["lerobot_act[resnet18]"]["infer_ms"]
        )
    return {
        "benchmark": "policy",
        "environment": environment(),
        "config": {
            "size": size,
            "batch_size": batch_size,
            "device": device,
            "train_repeats": train_repeats,
            "inputs": {k: list(v.shape) for k, v in inputs.items()},
        },
        "rows": rows,
        "ratios": ratios,
    }


def format_table(result: dict) -> str:
    lines = [f"{'method':<24} {'params':>10} {'train_step_ms':>14} {'infer_ms':>9}"]
    for r in result["rows"]:
        lines.append(f"{r['method']:<24} {r['params']:>10,} {r['train_step_ms']:>14.1f} {r['infer_ms']:>9.2f}")
    for k, v in result["ratios"].items():
        lines.append(f"{k}: {v:.3f}")
    env = result["environment"]
    lines.append(f"batch {result['config']['batch_size']}, torch {env['torch']}, {env['torch_threads']} thread(s), "
                 f"{env['processor']}")  # fmt: skip
    return "\n".join(lines)
