"""The command line: help, the main job (`sata hand`), the benchmark's JSON, the URDF check."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sata.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sata.cli", *args], capture_output=True, text=True, check=False)


def test_help_lists_the_subcommands():
    result = run_cli("--help")
    assert result.returncode == 0
    for name in ("hand", "bench", "urdf"):
        assert re.search(rf"^\s+{name}\s", result.stdout, re.M), result.stdout


def test_hand_prints_poses_that_agree_with_mujoco(capsys):
    assert main(["hand", "--side", "bimanual", "--pose", "pinch"]) == 0
    out = capsys.readouterr().out
    assert "left_thumb_tactile" in out and "right_little_tactile" in out
    m = re.search(r"max position error (\S+) m, max rotation error (\S+) rad", out)
    assert m and float(m.group(1)) < 1e-9 and float(m.group(2)) < 1e-9
    gaps = [float(g) for g in re.findall(r"pads? centres (\S+) mm apart", out)]
    assert len(gaps) == 2 and all(g < 3.0 for g in gaps)


def test_hand_with_a_user_urdf(capsys, tmp_path):
    from test_kinematics_mujoco import OTHER_SENSORS, write_other_urdf

    urdf = write_other_urdf(tmp_path)
    assert main(["hand", "--urdf", urdf, "--base-link", "hand", "--sensors", *OTHER_SENSORS]) == 0
    out = capsys.readouterr().out
    m = re.search(r"max position error (\S+) m", out)
    assert m and float(m.group(1)) < 1e-9


LEAP_LIKE = str(Path(__file__).parent / "fixtures" / "leap_like_hand.urdf")
LEAP_ARGS = ["hand", "--urdf", LEAP_LIKE, "--base-link", "palm_lower", "--sensors", "index_tip_head", "thumb_tip_head"]


def _origin(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF: R = Rz Ry Rx
    T[:3, 3] = xyz
    return T


def test_hand_on_a_plain_user_urdf_with_fixed_sensor_links_and_no_meshes(capsys):
    """No <mujoco> tag (MuJoCo would merge the fixed sensor links), absent mesh files (MuJoCo would not load):
    the comparison runs on an adapted copy and says which meshes it replaced; --pose zero is honoured."""
    assert main([*LEAP_ARGS, "--pose", "zero"]) == 0
    out = capsys.readouterr().out
    assert "joints (3): pose 'zero'" in out
    assert "note: 4 mesh file(s) not found" in out and "package://leap_hand/meshes/palm_lower.stl" in out
    m = re.search(r"max position error (\S+) m, max rotation error (\S+) rad", out)
    assert m and float(m.group(1)) < 1e-9 and float(m.group(2)) < 1e-9
    # At q = 0 the thumb pad is the product of its two joint origins in the file (the reference, by hand).
    T = _origin((-0.069, -0.002, -0.030), (0, 1.57, 0)) @ _origin((0, -0.06, -0.015), (0, 0, 3.14))
    row = next(line for line in out.splitlines() if line.startswith("thumb_tip_head"))
    np.testing.assert_allclose([float(v) for v in row.split()[1:4]], T[:3, 3] * 1e3, atol=0.006)


def test_hand_random_pose_with_urdf_and_pinch_refused(capsys):
    assert main([*LEAP_ARGS, "--pose", "pinch"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: --pose pinch is the packaged hand's pinch; with --urdf use zero or random"
    )
    assert main([*LEAP_ARGS, "--pose", "random", "--seed", "3"]) == 0
    assert "pose 'random'" in capsys.readouterr().out


def test_unknown_urdf_tags_are_one_warning_per_file(caplog, tmp_path):
    """LEAP Hand's <joint_properties> in every joint: one line naming the tag, once per file and process."""
    import logging
    import shutil

    import torch

    from sata.kinematics import SensorKinematics

    urdf = str(shutil.copy(LEAP_LIKE, tmp_path / "hand.urdf"))  # a path this process has not loaded yet
    with caplog.at_level(logging.WARNING, logger="sata.kinematics.sensor_kinematics"):
        for _ in range(2):
            SensorKinematics.from_urdf(urdf, ["1", "3", "12"], "palm_lower", ["index_tip_head"], dtype=torch.float64)
    warnings = [r.getMessage() for r in caplog.records if "joint_properties" in r.getMessage()]
    assert warnings == [f"{urdf}: tags that kinematics does not use, ignored: <joint_properties> (3x)"]


def test_bench_kinematics_writes_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench", "kinematics", "--batches", "1", "4", "--budget-s", "0.05", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    rows = result["rows"]
    assert {(r["backend"], r["frame"], r["batch"]) for r in rows} == {
        (b, f, n) for b in ("paths", "pytorch_kinematics") for f in ("hand", "world") for n in (1, 4)
    }
    for r in rows:
        assert r["sensors"] == 10 and r["ms_median"] > 0 and r["ms_p10"] <= r["ms_median"] <= r["ms_p90"]
    assert result["environment"]["torch_threads"] == 1
    assert "ms_median" in capsys.readouterr().out


def test_urdf_check_passes_on_the_packaged_files():
    assert main(["urdf", "check"]) == 0


def test_bench_policy_writes_a_row_per_method(tmp_path, capsys):
    path = tmp_path / "policy.json"
    args = ["bench", "policy", "--methods", "tactile_flat", "sata", "--batch-size", "2", "--repeats", "1"]
    assert main([*args, "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    methods = [r["method"] for r in result["rows"]]
    assert methods == ["tactile_flat", "sata", "vision_only[resnet18]", "lerobot_act[resnet18]"]
    for r in result["rows"]:
        assert set(r) == {"method", "params", "train_step_ms", "infer_ms"} and r["params"] > 0
    assert result["rows"][1]["params"] > result["rows"][0]["params"]  # FiLM and the Fourier encoder
    assert "sata_over_tactile_flat_train" in result["ratios"]


@pytest.mark.parametrize(
    "argv",
    [
        ["experts", "--task", "nope"],
        ["eval", "--policy", "x", "--task", "nope"],
        ["bench", "sim", "--tasks", "nope"],
        ["render", "--task", "nope", "--seed", "0", "--out", "x.mp4"],
    ],
)
def test_unknown_task_lists_the_known_ones(argv, capsys):
    from sata.envs import TASKS

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "'nope'" in err and all(t in err for t in TASKS)


def test_experts_writes_rates_for_both_experts(tmp_path, capsys):
    out = tmp_path / "experts.json"
    assert main(["experts", "--task", "usb_insert", "--episodes", "2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["task"] == "usb_insert" and len(report["expert_episodes"]) == 2
    assert [e["seed"] for e in report["blind_episodes"]] == [0, 1]
    ok = sum(e["is_success"] for e in report["expert_episodes"])
    assert report["expert_success_rate"] == ok / 2
    assert {"blind_success_rate", "expert_first_contact_success_rate", "expert_completion_time_s"} <= set(report)


def test_experts_run_on_the_task_variant_env_names(tmp_path, capsys):
    """``sata experts --env``: with the grasp's offsets zeroed the blind expert's nominal belief is the truth, so it
    mates on seeds where it fails on the default task; the variant is recorded; a misspelt field is one line."""
    out = tmp_path / "experts.json"
    zero = ["--env", "grasp_offset_x_m=0", "--env", "grasp_offset_y_m=0", "--env", "grasp_yaw_rad=0"]
    assert main(["experts", "--task", "usb_insert", "--episodes", "2", "--json", str(out), *zero]) == 0
    report = json.loads(out.read_text())
    assert report["env_overrides"] == {"grasp_offset_x_m": 0, "grasp_offset_y_m": 0, "grasp_yaw_rad": 0}
    assert [e["is_success"] for e in report["blind_episodes"]] == [True, True], report["blind_episodes"]
    assert main(["experts", "--task", "usb_insert", "--episodes", "2", "--json", str(out)]) == 0
    assert not all(e["is_success"] for e in json.loads(out.read_text())["blind_episodes"])
    capsys.readouterr()
    assert main(["experts", "--task", "usb_insert", "--episodes", "1", "--env", "grasp_yw_rad=0"]) == 2
    assert "grasp_yw_rad" in capsys.readouterr().err


def test_experts_past_the_collection_seeds_is_one_line(capsys):
    """The experts run on collection seeds; an offset that leaves their range says so (no traceback)."""
    assert main(["experts", "--task", "usb_insert", "--episodes", "2", "--seed-start", "1000000"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: collection seeds 1000000..1000001 would leave the collection range"), err


def test_demo_with_a_count_under_one_is_one_line_and_writes_nothing(tmp_path, capsys):
    for flag in ("--demos", "--steps", "--eval-episodes"):
        assert main(["demo", "--out", str(tmp_path / "demo"), flag, "0"]) == 2
        assert capsys.readouterr().err == f"error: {flag} 0: expected at least 1\n"
    assert not (tmp_path / "demo").exists()


def test_an_expert_a_task_lacks_is_named_with_the_ones_it_has(tmp_path, capsys):
    assert main(["collect", "--task", "usb_insert", "--episodes", "1", "--out", str(tmp_path / "d"),
                 "--expert", "observed", "--no-progress"]) == 2  # fmt: skip
    assert "no 'observed' expert; its experts: privileged, blind" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_eval_refuses_contradictory_inference_settings(capsys):
    assert main(["eval", "--policy", "nowhere", "--task", "card_slide", "--n-action-steps", "5",
                 "--temporal-ensemble", "0.01"]) == 2  # fmt: skip
    assert "n_action_steps must be 1" in capsys.readouterr().err


def test_collect_refuses_a_negative_hold_after_success(tmp_path, capsys):
    assert main(["collect", "--task", "card_slide", "--episodes", "1", "--out", str(tmp_path / "d"),
                 "--hold-after-success", "-1", "--no-progress"]) == 2  # fmt: skip
    assert "--hold-after-success -1.0: expected seconds >= 0" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_env_overrides_of_collect_and_eval_are_checked_before_any_work(tmp_path, capsys):
    """``--env KEY=VALUE`` names a field of the task's config: a misspelt one is one line that lists the
    fields, before a folder is created or a checkpoint is read; the fields with their own flags say which."""
    out = tmp_path / "d"
    assert main(["collect", "--task", "card_slide", "--episodes", "1", "--out", str(out),
                 "--env", "fan_offst_deg=0"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "--env fan_offst_deg=0: unknown CardSlideConfig fields ['fan_offst_deg']" in err and "fan_offset_deg" in err
    assert not out.exists()
    assert main(["collect", "--task", "card_slide", "--episodes", "1", "--out", str(out),
                 "--env", "privileged_state=true"]) == 2  # fmt: skip
    assert "--env privileged_state: use --privileged-state" in capsys.readouterr().err
    assert main(["eval", "--policy", "nowhere", "--task", "card_slide", "--env", "fan_tol=3"]) == 2
    assert "unknown CardSlideConfig fields ['fan_tol']" in capsys.readouterr().err
    # A valid field is recorded with the task's config, and a rerun with another value is refused (not mixed).
    import json

    assert main(["collect", "--task", "card_slide", "--episodes", "1", "--out", str(out), "--env", "fan_offset_deg=0",
                 "--no-progress"]) == 0  # fmt: skip
    meta = json.loads((out / "meta" / "sata.json").read_text())
    assert meta["env"]["task_config"]["fan_offset_deg"] == 0 and len(meta["episodes"]) == 1
    capsys.readouterr()
    assert main(["collect", "--task", "card_slide", "--episodes", "2", "--out", str(out), "--no-progress"]) == 2
    assert "task_config.fan_offset_deg (recorded 0, requested 8.0)" in capsys.readouterr().err


def test_arguments_no_run_can_use_are_refused_in_one_line(tmp_path, capsys):
    from sata.envs import make

    assert main(["collect", "--task", "card_slide", "--episodes", "0", "--out", str(tmp_path / "d")]) == 2
    assert "--episodes 0: expected at least 1 episode" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # nothing written
    assert main(["tables", "--out", str(tmp_path / "typo")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["tables", "--out", str(tmp_path / "empty")]) == 2
    assert "no runs with an eval.json" in capsys.readouterr().err
    for field, value, expected in [("episode_s", -1.0, "episode_s = -1.0: expected a time limit > 0 s"),
                                   ("hold_after_success_s", -0.5, "expected seconds >= 0"),
                                   ("base_yaw_rad", -0.1, "half-widths")]:  # fmt: skip
        with pytest.raises(ValueError, match=re.escape(expected)):
            make("usb_insert", **{field: value})
