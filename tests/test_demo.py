"""``sata demo`` end to end, tiny (2 demonstrations of the demo's usb_mate, 2 training steps, one 1-second
evaluation episode): it says its recipe in one line, trains ``sata`` without cameras on the preset's task
variant, and its closing line reports the evaluation that ``eval.json`` holds."""

from __future__ import annotations

import json
import re

from sata.experiments import plan, protocol


def test_demo_prints_its_recipe_and_the_evaluations_rate(tmp_path):
    lines: list[str] = []
    protocol.run_demo(tmp_path / "demo", print_fn=lines.append, demos=2, steps=2, eval_episodes=1,
                      eval_env_overrides={"episode_s": 1.0}, n_videos=0)  # fmt: skip
    assert f"[demo] recipe: {plan.PRESETS['demo'].scaled_down}" in lines
    rdir = tmp_path / "demo/runs/usb_mate/sata/seed0"
    config = json.loads((rdir / "config.json").read_text())
    assert "--policy.use_cameras=False" in config["train_command"]
    assert config["collect_env_overrides"] == plan.DEMO_USB_MATE_ENV
    assert config["dataset"]["expert"] == "observed"
    ev = json.loads((rdir / "eval.json").read_text())
    assert ev["env_overrides"] == {**plan.DEMO_USB_MATE_ENV, "episode_s": 1.0}
    pattern = re.compile(r"\[demo\] usb_mate/sata/seed0: (\d+) of (\d+) evaluation episodes succeeded, "
                         r"SR (\d+) % \(95 % interval (\d+)-(\d+) %\)")  # fmt: skip
    (result,) = [m for line in lines if (m := pattern.match(line))]
    wins, n, rate, lo, hi = map(int, result.groups())
    assert (wins, n) == (sum(r["is_success"] for r in ev["episode_records"]), 1)
    assert (rate, lo, hi) == tuple(round(100 * x) for x in (ev["success_rate"], *ev["success_rate_ci"]))
