"""The benchmark's executors and data-parallel training, tiny (usb_insert, 2 demonstrations, a few training steps
at batch 2, one 1-second evaluation episode):

- the smoke preset, shortened, through the Ray executor on a local 2-CPU Ray instance writes the same evaluation
  results, loss curves and tables as the local executor (the reference: the code path test_benchmark_e2e.py
  checks);
- a benchmark killed mid-training under Ray leaves no training behind, and a rerun resumes it from its
  checkpoint;
- a 2-process ``accelerate launch`` training on CPU (gloo) runs, saves its one checkpoint, and its loss falls.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sata.experiments import protocol
from sata.experiments.steps import last_checkpoint, parse_loss

TINY = dict(tasks=["usb_insert"], methods=["sata", "vision_only"], seeds=[0], demos=2, steps=2, batch_size=2,
            eval_episodes=1, eval_env_overrides={"episode_s": 1.0}, n_videos=0)  # fmt: skip
RUNS = ("usb_insert/sata/seed0", "usb_insert/vision_only/seed0")


def _results(out) -> dict:
    """What must not depend on the executor: every run's trained weights, evaluation (less wall-clock times and
    paths), loss curve, and the tables."""
    from safetensors.torch import load_file

    found = {}
    for key in RUNS:
        rdir = out / "runs" / key
        ev = json.loads((rdir / "eval.json").read_text())
        ev.pop("wall_s"), ev.pop("policy_path")
        for record in ev["episode_records"]:
            record.pop("wall_s")
        loss = json.loads((rdir / "loss.json").read_text())
        weights = load_file(rdir / "train/checkpoints/last/pretrained_model/model.safetensors")
        found[key] = {
            "eval": json.dumps(ev, sort_keys=True),  # as text: NaN (no success, no time) equals NaN
            "loss": {k: loss[k] for k in ("steps", "loss", "l1_loss", "kld_loss", "grdn")},
            "weights": {k: hashlib.sha256(v.numpy().tobytes()).hexdigest() for k, v in weights.items()},  # bit for bit
        }
    found["table1.csv"] = (out / "tables/table1.csv").read_text()
    return found


@pytest.fixture(scope="module")
def local_benchmark(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "bench"
    summary = protocol.run_benchmark(out, "smoke", print_fn=lambda s: None, **TINY)
    assert [r["status"] for r in summary["runs"]] == ["ran", "ran"]
    return out


def test_ray_executor_gives_the_local_executors_results(local_benchmark, tmp_path):
    """The shortened smoke preset on a local 2-CPU Ray instance (both trainings side by side): the same weights,
    evaluations, loss curves and tables as the local executor."""
    out = tmp_path / "bench"
    lines: list[str] = []
    ray_options = {"executor": "ray", "executor_options": {"num_cpus": 2}}
    summary = protocol.run_benchmark(out, "smoke", print_fn=lines.append, **ray_options, **TINY)
    assert [(r["key"], r["status"]) for r in summary["runs"]] == [(k, "ran") for k in RUNS]
    assert summary["failed"] == []
    assert _results(out) == _results(local_benchmark)
    # Progress as the local executor reports it: which run, k of n, and an ETA.
    assert any(line.startswith("[1/2 usb_insert/sata/seed0] training sata") and "ETA" in line for line in lines)
    assert any(line.startswith("[2/2 usb_insert/vision_only/seed0] eval.json:") for line in lines)


def _trainings(out) -> list[int]:
    """Pids of lerobot-train processes writing under ``out``."""
    pids = []
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if "sata.experiments.train_entry" in cmd and str(out) in cmd:
                pids.append(int(pid))
    return pids


def _published_steps(ckpts: Path) -> list[int]:
    return [int(p.name) for p in ckpts.iterdir() if p.name.isdigit()] if ckpts.is_dir() else []


_WATCHER = """
import sys, time
from sata.experiments.executors import ray_cluster as rc
driver = {"machine": rc._this_machine(), "pid": int(sys.argv[1]), "ticks": int(sys.argv[2])}
rc._watch_driver(driver)
print("watching", flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_task_ends_when_its_driver_is_gone():
    """The watch a Ray task starts on the driver's machine: the worker exits (status 1) within a second of the
    driver's death, and a driver it cannot see as itself (another start time: a reused pid, another pid
    namespace) arms nothing."""
    driver = subprocess.Popen(["sleep", "60"])
    stat = Path(f"/proc/{driver.pid}/stat").read_text()
    ticks = int(stat.rsplit(")", 1)[1].split()[19])  # proc(5): starttime, field 22
    watched = subprocess.Popen([sys.executable, "-c", _WATCHER, str(driver.pid), str(ticks)],
                               stdout=subprocess.PIPE, text=True)  # fmt: skip
    unarmed = subprocess.Popen([sys.executable, "-c", _WATCHER, str(driver.pid), str(ticks + 1)],
                               stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert watched.stdout.readline() == "watching\n" and unarmed.stdout.readline() == "watching\n"
        time.sleep(0.6)
        assert watched.poll() is None  # the driver lives: the task goes on
        driver.kill()  # not reaped yet: a zombie counts as gone
        t0 = time.monotonic()
        assert watched.wait(timeout=10) == 1
        assert time.monotonic() - t0 < 2.0
        assert unarmed.poll() is None
    finally:
        for proc in (driver, watched, unarmed):
            if proc.poll() is None:
                proc.kill()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_under_ray_resumes(local_benchmark, tmp_path):
    """SIGKILL to a Ray benchmark mid-training: no training is left running, and a rerun resumes the run from its
    last checkpoint and finishes it. The other run of the plan fails (its folder holds something else) without
    stopping it, and is reported."""
    out = tmp_path / "bench"
    (out / "data").mkdir(parents=True)
    os.symlink(local_benchmark / "data/usb_insert", out / "data/usb_insert")  # the same demonstrations
    bad = out / "runs/usb_insert/vision_only/seed0"
    bad.mkdir(parents=True)
    (bad / "notes.txt").write_text("not a run")
    args = [sys.executable, "-m", "sata.cli", "benchmark", "--preset", "smoke", "--out", str(out), "--executor", "ray",
            "--ray-cpus", "2", "--demos", "2", "--steps", "99", "--checkpoints", "3", "--batch-size", "2",
            "--eval-episodes", "1", "--eval-env", "episode_s=1.0", "--videos", "0"]  # fmt: skip
    rdir = out / "runs/usb_insert/sata/seed0"
    train = rdir / "train"
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        # A published checkpoint (a rename makes <step>/ appear whole) is looked for by name: verifying it here
        # (hashing every file) took long enough on a loaded machine for the run to finish first.
        while not _published_steps(train / "checkpoints"):
            assert proc.poll() is None and time.monotonic() < deadline, "no checkpoint before the benchmark ended"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)  # the hardest stop: no handler runs in the driver
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 60
    while _trainings(out) and time.monotonic() < deadline:  # Ray's workers, and their trainings, die with it
        time.sleep(0.5)
    assert _trainings(out) == []
    stopped_at = last_checkpoint(train)[1]
    # A checkpoint every 33 steps. The training dies when its worker sees the driver gone (polled every 0.25 s);
    # before that watch, Ray's own notice took long enough on a loaded machine for all 99 steps to finish (CI).
    assert 33 <= stopped_at < 99 and not (rdir / "eval.json").exists()

    done = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert done.returncode == 1, done.stderr[-3000:]  # the tampered run failed, and only it
    assert "1 runs failed: usb_insert/vision_only/seed0" in done.stderr
    assert "1 of 2 runs finished; 1 failed: usb_insert/vision_only/seed0 (train: RunConfigMismatchError" in done.stdout
    log = (rdir / "train.log").read_text()
    assert f"session start_step={stopped_at} " in log and "--resume=true" in log
    assert last_checkpoint(train)[1] == 99 and (rdir / "eval.json").is_file()
    assert parse_loss(log)["steps"] == list(range(1, 100))  # both sessions' steps, each logged once
    assert sorted(p.name for p in bad.iterdir()) == ["notes.txt"]  # left as it was


def test_two_process_accelerate_training_on_cpu(local_benchmark, tmp_path):
    """``train_processes=2``: accelerate launches two ranks (gloo on CPU); batch 4 is 2 a process."""
    data_root = next((local_benchmark / "data").iterdir())
    meta = json.loads((data_root / "meta/sata.json").read_text())
    data = {"root": str(data_root), "repo_id": meta["repo_id"], "episodes": [0, 1], "expert": "privileged",
            "all_episodes": True, "frames": sum(e["frames"] for e in meta["episodes"])}  # fmt: skip
    preset = dataclasses.replace(protocol.PRESETS["smoke"], checkpoints=1)
    spec = protocol.RunSpec("usb_insert", "sata", 0)
    config = protocol.resolve_config(spec, preset, data, demos=2, epochs=None, steps=12, batch_size=4, lr=1e-4,
                                     device="cpu", eval_episodes=1)  # fmt: skip
    config.update(train_threads=1, train_processes=2)
    rdir = tmp_path / "run"
    rdir.mkdir()
    config["train_command"] = protocol.train_command(config, rdir / "train")
    assert "--batch_size=2" in config["train_command"] and "--num_processes=2" in config["train_command"]
    info = protocol.train_run(rdir, config)
    assert info["step"] == 12
    log = (rdir / "train.log").read_text()
    assert "Effective batch size: 2 x 2 = 4" in log  # two ranks of 2 samples each
    ckpts = sorted(p.name for p in (rdir / "train/checkpoints").iterdir())
    assert ckpts == ["000012", "last"]
    assert (rdir / "train/checkpoints/last/pretrained_model/model.safetensors").is_file()
    loss = parse_loss(log)["loss"]
    assert len(loss) == 12 and sum(loss[-3:]) < sum(loss[:3]), loss
