"""End to end through LeRobot: a tiny LeRobotDataset made here, `lerobot-train --policy.type=sata` for a few
steps, then the checkpoint reloads with `from_pretrained` and drives `select_action` through its processors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sata.robot import FINGERS, ROBOT_JOINTS


def make_tiny_dataset(root: Path, episodes: int = 2, frames: int = 20, head_hw: tuple[int, int] = (32, 32),
                      hold: bool = False):
    """Random frames; ``hold``: every action is its state plus 1 mrad (or mm) of noise, so a policy trained on it
    (with ``action_residual``, which needs offsets that vary) holds still."""
    from lerobot.datasets import LeRobotDataset

    J = len(ROBOT_JOINTS)
    image = {"dtype": "image", "names": ["height", "width", "channel"]}
    features = {
        "observation.state": {"dtype": "float32", "shape": (J,), "names": list(ROBOT_JOINTS)},
        "action": {"dtype": "float32", "shape": (J,), "names": list(ROBOT_JOINTS)},
        "observation.images.head": {**image, "shape": (*head_hw, 3)},
    }
    for f in FINGERS:
        features[f"observation.images.tactile_{f}"] = {**image, "shape": (16, 16, 3)}
    ds = LeRobotDataset.create(repo_id="local/sata_tiny", fps=30, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        for _ in range(frames):
            state = rng.uniform(-0.3, 0.3, J).astype(np.float32)
            frame = {
                "observation.state": state,
                "action": (state + rng.normal(0, 1e-3, J).astype(np.float32)) if hold
                else rng.uniform(-0.3, 0.3, J).astype(np.float32),
                "observation.images.head": rng.integers(0, 255, (*head_hw, 3), dtype=np.uint8),
                "task": "touch",
            }
            for f in FINGERS:
                frame[f"observation.images.tactile_{f}"] = rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds


def test_lerobot_train_then_reload_and_select_action(tmp_path):
    data, out = tmp_path / "data", tmp_path / "train"
    make_tiny_dataset(data)
    lerobot_train = Path(sys.executable).parent / "lerobot-train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp_path / "hf")}
    cmd = [str(lerobot_train), "--policy.type=sata", "--policy.method=sata", "--policy.chunk_size=8",
           "--policy.n_action_steps=4", "--dataset.repo_id=local/sata_tiny", f"--dataset.root={data}",
           "--steps=3", "--batch_size=2", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--wandb.enable=false", "--save_freq=3", "--log_freq=1", f"--output_dir={out}"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, check=False)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "step:3" in result.stdout + result.stderr

    model_dir = out / "checkpoints" / "000003" / "pretrained_model"
    # The plugin made the checkpoint atomic and self-checking (sata.utils.checkpoints) inside plain lerobot-train.
    from sata.utils.checkpoints import MANIFEST, verify_checkpoint

    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["000003", "last"]
    manifest = json.loads((model_dir.parent / MANIFEST).read_text())["files"]
    assert {"pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors"} <= set(manifest)
    assert verify_checkpoint(model_dir.parent) == []
    config = json.loads((model_dir / "config.json").read_text())
    assert config["type"] == "sata" and config["method"] == "sata"

    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    import lerobot_policy_sata  # noqa: F401  (outside LeRobot's CLIs, import the plugin before loading)
    from sata.policies.sata import SataPolicy

    policy = SataPolicy.from_pretrained(model_dir)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    ds = LeRobotDataset("local/sata_tiny", root=data)
    # The state statistics of the dataset were saved with the weights.
    torch.testing.assert_close(
        policy.model.state_mean, torch.as_tensor(ds.meta.stats["observation.state"]["mean"]).float()
    )
    frame = ds[0]
    obs = {k: v for k, v in frame.items() if k.startswith("observation")}
    policy.reset()
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, len(ROBOT_JOINTS)) and torch.isfinite(action).all()

    # A damaged checkpoint: plain `lerobot-train --resume=true` refuses it in one line naming the file.
    weights = model_dir / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    resume = [str(lerobot_train), "--resume=true", f"--config_path={model_dir / 'train_config.json'}", "--steps=4"]
    result = subprocess.run(resume, capture_output=True, text=True, env=env, timeout=600, check=False)
    assert result.returncode == 2, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"error: cannot resume from {model_dir.parent}: {weights}: its bytes changed" in result.stderr
    assert "this run has no intact checkpoint" in result.stderr and "Traceback" not in result.stderr


def test_torchcodec_fallback_is_one_line_per_process(caplog):
    """Without a system FFmpeg, LeRobot logs torchcodec's whole loading traceback on every dataset open before
    falling back to PyAV; ``import sata`` makes that one line, once."""
    import logging

    from lerobot.utils.import_utils import get_safe_default_video_backend

    import sata  # noqa: F401  (installs the filter)

    with caplog.at_level(logging.WARNING):
        backends = [get_safe_default_video_backend() for _ in range(3)]
    texts = [r.getMessage() for r in caplog.records if "torchcodec" in r.getMessage()]
    if backends[0] == "torchcodec":  # a machine with FFmpeg: nothing to say
        assert texts == []
    else:
        assert backends == ["pyav"] * 3 and len(texts) <= 1 and all("\n" not in t for t in texts)


@pytest.mark.parametrize(
    "argv",
    [["--policy.type=sata", "--policy.method=bogus"], ["--policy.type", "sata", "--policy.method", "bogus"]],
)
def test_train_entry_names_an_unknown_method_with_the_known_ones(argv, monkeypatch, capsys):
    """draccus reports SataConfig's ValueError as "Couldn't instantiate class SataConfig"; ours is kept."""
    from sata.experiments import train_entry

    monkeypatch.setattr(sys, "argv", ["train_entry", *argv, "--dataset.repo_id=x"])
    monkeypatch.setattr(train_entry, "install", lambda: pytest.fail("training started"))
    with pytest.raises(SystemExit) as e:
        train_entry.main()
    assert e.value.code == 2
    from sata.policies.sata import METHODS

    assert capsys.readouterr().err.strip() == (
        f"error: --policy.method=bogus: unknown method 'bogus'; known: {', '.join(METHODS)}"
    )


@pytest.mark.parametrize(("flag", "expected"), [
    ("--policy.method=bogus", "unknown method 'bogus'; known: vision_only, tactile_flat"),
    ("--policy.dim_model=66", "dim_model (66) must be a multiple of n_heads (4)"),
])  # fmt: skip
def test_lerobot_parser_keeps_our_config_errors(flag, expected):
    """`lerobot-train` parses its arguments with draccus, which turns a ValueError from a config's __post_init__
    into "Couldn't instantiate class SataConfig"; ours must reach the user with the field and the known names."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    import sata.policies.sata  # noqa: F401  (registers --policy.type=sata)

    with pytest.raises(draccus.utils.ParsingError) as e:  # lerobot-train prints it as "error: <message>"
        draccus.parse(TrainPipelineConfig, args=["--policy.type=sata", flag, "--dataset.repo_id=local/x"])
    assert expected in str(e.value), str(e.value)
