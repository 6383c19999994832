"""The paper's experimental protocol ("Experimental Setup": 200 demonstrations per task, 20 epochs at batch 64,
Adam at 1e-4, 3 seeds; Tables I and II) as independent, restartable runs.

A benchmark is a list of runs ``(task, method, seed)``. Each run owns one folder
``<out>/runs/<task>/<method>/seed<k>/`` (``<out>/transfer/...`` for the transfer experiment) with:

- ``config.json``: the exact resolved configuration (preset, method, seed, demos, epochs, steps, batch size,
  lr, dataset path, env overrides, the ``lerobot-train`` command, git commit);
- ``train/``: ``lerobot-train``'s output dir, checkpoints under ``train/checkpoints/<step>/pretrained_model``
  and ``train/checkpoints/last`` (run as ``python -m sata.experiments.train_entry``: LeRobot's own
  ``lerobot-train`` main with a 16x faster, identical reading of the action chunks); ``train.log`` (its log)
  and ``loss.json`` (the loss curve read from it);
- ``eval.json``: ``sata.eval.rollout.evaluate``'s result (``eval_source.json`` too in the transfer experiment).

Demonstrations are collected once per task into ``<out>/data/<task>`` with ``sata.data.collect.collect``
(which resumes). A run whose ``eval.json`` exists and whose configuration is unchanged is skipped; an
interrupted training resumes from its last checkpoint (``lerobot-train --resume=true --config_path=...``) or,
without one, restarts from scratch. Runs share nothing but the dataset, so ``--only`` and ``--shard i/n``
spread them over processes or machines.

Presets (``PRESETS``): ``paper`` is the paper's recipe; ``cpu`` keeps its data and epochs and scales the policy
down to fit two CPU cores; ``demo`` is the 15-minute demonstration of ``sata demo``. Every preset states what it
scales down, and the tables repeat it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sata.utils.io import atomic_write_json

MAIN_METHODS = ("vision_only", "tactile_flat", "tactile_global", "sata")
"""Table I's columns: the three baselines and SaTA."""
ABLATION_METHODS = ("sata", "sata_concat", "sata_raw_pose", "sata_world")
"""Table II's rows: SaTA, w/o FiLM, w/o Fourier, world frame."""
ABLATION_TASK = "card_slide"
"""The paper runs the ablation on card sliding; without that task, on every task."""
TRANSFER_METHODS = ("sata", "sata_world", "tactile_global")
EXPERIMENTS = ("main", "transfer")
FORMAT = "sata-benchmark-run/1"


@dataclass(frozen=True)
class Preset:
    """A named protocol. ``steps`` (when set) fixes the training steps instead of ``epochs``."""

    name: str
    size: str  # the policy's size preset (--policy.size)
    demos: int  # demonstrations per task
    epochs: float
    batch_size: int
    lr: float
    seeds: tuple[int, ...]
    eval_episodes: int
    device: str = "cpu"
    steps: int | None = None
    tasks: tuple[str, ...] | None = None  # None: every registered task
    methods: tuple[str, ...] | None = None  # None: Table I's methods everywhere, Table II's on the ablation task
    n_videos: int = 0  # videos of the first evaluation episodes of each run
    checkpoints: int = 4  # checkpoints per training (resume points); only the last is kept at the end
    keep_checkpoints: bool = False  # keep every checkpoint (the ladder evaluates them by rollouts)
    # Which scripted expert records the demonstrations: "privileged", "blind", "observed", or "auto" (the
    # observed expert where the task has one: its actions are a function of what the policy observes).
    expert: str = "privileged"
    # Record observation.environment_state (the privileged state) too, so that the ladder's rung 0 can train
    # on the same demonstrations; the paper's methods ignore it.
    privileged_state: bool = False
    # Record this long after each demonstration's success (TaskConfig.hold_after_success_s): the demonstrations
    # then show what follows reaching the goal (lifting off and staying off), not an episode cut at success.
    hold_after_success_s: float = 0.0
    # How the trained policies run in evaluation (sata.eval.rollout.inference_settings); empty: as trained.
    inference: dict = field(default_factory=dict)
    scaled_down: str = ""  # what differs from the paper's recipe, said in the output and in the tables

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS: dict[str, Preset] = {
    # The paper's three tasks (its USB-C row is the bimanual usb_mate).
    "paper": Preset("paper", "paper", demos=200, epochs=20, batch_size=64, lr=1e-4, seeds=(0, 1, 2),
                    eval_episodes=20, device="cuda", tasks=("usb_mate", "bulb_install", "card_slide")),
    # The recipe docs/results.md measured on card_slide: the observed expert, 0.5 s recorded past each success,
    # 200 demonstrations, the paper's 20 epochs (rung 0 rose from 35 % at 3,000 steps, 5 epochs, to 80 % at
    # 12,000, 20 epochs), the cpu-size policy (chunks predicted as offsets from the state), 20 evaluation
    # episodes with temporal ensembling.
    # Its tasks: the learning issue's three (the one-handed usb_insert in place of usb_mate).
    "cpu": Preset("cpu", "cpu", demos=200, epochs=20, batch_size=64, lr=1e-4, seeds=(0, 1, 2), eval_episodes=20,
                  tasks=("card_slide", "usb_insert", "bulb_install"), expert="auto",
                  privileged_state=True, hold_after_success_s=0.5,
                  inference={"n_action_steps": 1, "temporal_ensemble_coeff": 0.01},
                  scaled_down="the cpu-size policy (narrow CNNs on 64x64 cameras and 16x16 pads, width 64, 2+2 "
                  "layers, chunks of 20 predicted as offsets from the joint state), temporal ensembling (0.01) in "
                  "evaluation"),
    "demo": Preset("demo", "cpu", demos=16, epochs=0, batch_size=32, lr=1e-4, seeds=(0,), eval_episodes=5,
                   steps=200, tasks=("usb_insert",), methods=("sata", "vision_only"), n_videos=1, checkpoints=1,
                   scaled_down="usb_insert only, sata and vision_only, 16 demonstrations, 200 training steps at "
                   "batch 32 (about 6 epochs), one seed, 5 evaluation episodes, the cpu-size policy: a "
                   "15-minute demonstration of the pipeline, not a measurement"),
}  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    task: str
    method: str
    seed: int
    experiment: str = "main"

    @property
    def key(self) -> str:
        return f"{self.task}/{self.method}/seed{self.seed}"


def known_tasks() -> tuple[str, ...]:
    from sata.envs import TASKS

    return tuple(TASKS)


def check_names(tasks: Sequence[str] | None, methods: Sequence[str] | None) -> None:
    """A ValueError listing the known names for an unknown task or method."""
    from sata.policies.sata import METHODS

    for t in tasks or ():
        if t not in known_tasks():
            raise ValueError(f"unknown task {t!r}; known tasks: {', '.join(known_tasks())}")
    for m in methods or ():
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; known methods: {', '.join(METHODS)}")


def plan(
    preset: Preset,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    experiment: str = "main",
) -> list[RunSpec]:
    """The runs of a benchmark, in order (task, method, seed). Without ``methods``: Table I's methods on every
    task and Table II's ablations on ``card_slide`` (on every task if it is not registered); the transfer
    experiment's methods for ``experiment="transfer"``."""
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; known: {', '.join(EXPERIMENTS)}")
    tasks = list(tasks or preset.tasks or known_tasks())
    methods = methods or preset.methods
    check_names(tasks, methods)
    seeds = list(preset.seeds if seeds is None else seeds)
    runs = []
    for task in tasks:
        if methods:
            ms = list(methods)
        elif experiment == "transfer":
            ms = list(TRANSFER_METHODS)
        else:
            ablate = task == ABLATION_TASK or ABLATION_TASK not in known_tasks()
            ms = list(MAIN_METHODS) + [m for m in ABLATION_METHODS if ablate and m not in MAIN_METHODS]
        runs.extend(RunSpec(task, m, s, experiment) for m in ms for s in seeds)
    return runs


def select(runs: list[RunSpec], only: Sequence[str] | None = None, shard: str | None = None) -> list[RunSpec]:
    """``only``: keys ``task/method/seed<k>`` (a ``*`` matches anything in a part); ``shard``: ``i/n``, every
    n-th run from the i-th (0-based)."""
    if only:
        pats = [re.compile("^" + re.escape(o).replace(r"\*", "[^/]*") + "$") for o in only]
        runs = [r for r in runs if any(p.match(r.key) for p in pats)]
    if shard:
        m = re.fullmatch(r"(\d+)/(\d+)", shard)
        if not m or int(m[1]) >= int(m[2]):
            raise ValueError(f"--shard wants i/n with 0 <= i < n, got {shard!r}")
        i, n = int(m[1]), int(m[2])
        runs = runs[i::n]
    return runs


# ------------------------------------------------------------------------------------------------
# folders, regions and the dataset


def run_dir(out: str | Path, spec: RunSpec) -> Path:
    top = "runs" if spec.experiment == "main" else spec.experiment
    return Path(out) / top / spec.task / spec.method / f"seed{spec.seed}"


def transfer_regions(task: str, shift_m: float) -> tuple[dict, dict]:
    """(source, target) env overrides: the arm's nominal base moved by -shift_m and +shift_m in y. With the
    base's own +-5 cm randomisation, a shift of 8 cm leaves the two regions 6 cm apart."""
    from sata.envs import task_class

    x, y, z = task_class(task).config_class().base_pos_m
    return ({"base_pos_m": [x, round(y - shift_m, 6), z]}, {"base_pos_m": [x, round(y + shift_m, 6), z]})


def expert_for(preset: Preset, task: str) -> str:
    """The expert kind that records ``task``'s demonstrations under ``preset``."""
    if preset.expert != "auto":
        return preset.expert
    from sata.envs import task_class

    return "observed" if "observed" in task_class(task).expert_kinds else "privileged"


def dataset_dir(out: str | Path, task: str, collect_overrides: dict | None = None, expert: str = "privileged",
                privileged_state: bool = False, hold_after_success_s: float = 0.0) -> Path:  # fmt: skip
    """``<out>/data/<task>``, tagged with the expert (when not the privileged one), the privileged state, the
    hold after success and the env overrides, so that differently recorded demonstrations never share a
    folder."""
    tags = [f"expert={expert}"] if expert != "privileged" else []
    tags += ["state"] if privileged_state else []
    tags += [f"hold={hold_after_success_s:g}s"] if hold_after_success_s else []
    if tags:
        task = f"{task}+{'+'.join(tags)}"
    if not collect_overrides:
        return Path(out) / "data" / task
    tag = "_".join(f"{k}={'x'.join(f'{v:g}' for v in v) if isinstance(v, list | tuple) else v}"
                   for k, v in sorted(collect_overrides.items()))  # fmt: skip
    return Path(out) / "data" / f"{task}@{tag}"


def ensure_dataset(task: str, demos: int, root: Path, env_overrides: dict | None = None,
                   progress: bool = True, expert: str = "privileged") -> dict:  # fmt: skip
    """Collects (or resumes, or reuses) ``demos`` demonstrations; returns the episodes and frames to train on
    (the first ``demos`` episodes when the folder holds more)."""
    from sata.data.collect import collect, load_collection_metadata

    root = Path(root)
    if (root / "meta/sata.json").exists():
        have = load_collection_metadata(root)["episodes"]
        if len(have) < demos:
            collect(task, demos, root, env_overrides=env_overrides, progress=progress, commit_every=5, expert=expert)
    else:
        collect(task, demos, root, env_overrides=env_overrides, progress=progress, commit_every=5, expert=expert)
    meta = load_collection_metadata(root)
    episodes = meta["episodes"][:demos]
    return {
        "root": str(root.resolve()),
        "repo_id": meta["repo_id"],
        "episodes": [e["episode_index"] for e in episodes],
        "expert": expert,
        "all_episodes": len(meta["episodes"]) == len(episodes),
        "frames": sum(e["frames"] for e in episodes),
    }


def git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return sha + ("-dirty" if dirty else "")


# ------------------------------------------------------------------------------------------------
# the resolved configuration of one run

TRAIN_KEYS = ("format", "experiment", "preset", "task", "method", "seed", "size", "demos", "epochs", "steps",
              "batch_size", "lr", "device", "dataset", "collect_env_overrides", "policy_overrides")  # fmt: skip
"""Keys whose change invalidates the training (the run must be redone)."""
EVAL_KEYS = ("eval_episodes", "eval_env_overrides", "eval_source_env_overrides", "n_videos", "inference")
"""Keys whose change only invalidates the evaluation."""


def steps_for(epochs: float, frames: int, batch_size: int) -> int:
    """Training steps of ``epochs`` passes over ``frames`` samples: ceil(epochs * frames / batch)."""
    return max(1, math.ceil(epochs * frames / batch_size))


def resolve_config(
    spec: RunSpec,
    preset: Preset,
    data: dict,
    *,
    demos: int,
    epochs: float | None,
    steps: int | None,
    batch_size: int,
    lr: float,
    device: str,
    eval_episodes: int,
    collect_env_overrides: dict | None = None,
    eval_env_overrides: dict | None = None,
    eval_source_env_overrides: dict | None = None,
    policy_overrides: dict | None = None,
    n_videos: int = 0,
) -> dict:
    if steps is None:
        steps = steps_for(epochs, data["frames"], batch_size)
        epochs_out = float(epochs)
    else:
        epochs_out = steps * batch_size / max(1, data["frames"])  # what the fixed steps amount to
    return {
        "format": FORMAT,
        "experiment": spec.experiment,
        "preset": preset.name,
        "scaled_down": preset.scaled_down,
        "task": spec.task,
        "method": spec.method,
        "seed": spec.seed,
        "size": preset.size,
        "demos": demos,
        "epochs": round(epochs_out, 4),
        "steps": int(steps),
        "batch_size": batch_size,
        "lr": lr,
        "optimizer": "adam",
        "device": device,
        "dataset": {k: data[k] for k in ("root", "repo_id", "episodes", "frames", "expert") if k in data},
        "collect_env_overrides": collect_env_overrides or {},
        "policy_overrides": policy_overrides or {},
        "eval_episodes": eval_episodes,
        "eval_env_overrides": eval_env_overrides or {},
        "eval_source_env_overrides": eval_source_env_overrides,
        "n_videos": n_videos,
        "inference": dict(preset.inference),
        "checkpoints": preset.checkpoints,
        "keep_checkpoints": preset.keep_checkpoints,
        "git_commit": git_commit(),
    }


def _diff(a: dict, b: dict, keys: Sequence[str]) -> list[str]:
    return [k for k in keys if json.loads(json.dumps(a.get(k))) != json.loads(json.dumps(b.get(k)))]


class RunConfigMismatchError(RuntimeError):
    """A run folder holds a run with a different training configuration."""


# ------------------------------------------------------------------------------------------------
# training through lerobot-train


def lerobot_train_executable() -> list[str]:
    """``lerobot-train`` (its ``main``) with the action-chunk loading fix of ``sata.experiments.train_entry``."""
    return [sys.executable, "-m", "sata.experiments.train_entry"]


def train_command(config: dict, out_dir: Path) -> list[str]:
    """The ``lerobot-train`` command line of a run (a fresh start)."""
    steps = config["steps"]
    save_freq = max(1, math.ceil(steps / max(1, config["checkpoints"])))
    log_freq = max(1, steps // 100)
    data = config["dataset"]
    cmd = [
        *lerobot_train_executable(),
        "--policy.type=sata",
        f"--policy.method={config['method']}",
        f"--policy.size={config['size']}",
        f"--policy.device={config['device']}",
        "--policy.push_to_hub=false",
        f"--policy.optimizer_lr={config['lr']}",
        f"--dataset.repo_id={data['repo_id']}",
        f"--dataset.root={data['root']}",
        f"--seed={config['seed']}",
        f"--steps={steps}",
        f"--batch_size={config['batch_size']}",
        # One DataLoader worker (LeRobot spawns it; it shares the frame cache of sata.data.cache) overlaps data
        # loading with the update; it costs a few seconds to start, so short runs load in the main process.
        # Either way the samples, and so the trained weights, are the same (tests/test_speed_options.py).
        f"--num_workers={1 if steps >= 100 else 0}",
        "--wandb.enable=false",
        f"--save_freq={save_freq}",
        f"--log_freq={log_freq}",
        f"--output_dir={out_dir.resolve()}",
        f"--job_name={config['task']}_{config['method']}_seed{config['seed']}",
    ]
    if not config.get("dataset_all_episodes", True):
        cmd.append(f"--dataset.episodes=[{','.join(map(str, data['episodes']))}]")
    cmd += [f"--policy.{k}={v}" for k, v in sorted(config["policy_overrides"].items())]
    return cmd


def last_checkpoint(train_dir: Path) -> tuple[Path, int] | None:
    """(pretrained_model dir, step) of ``train/checkpoints/last``, if it is complete."""
    last = train_dir / "checkpoints" / "last"
    try:
        step = json.loads((last / "training_state" / "training_step.json").read_text())["step"]
    except (OSError, ValueError, KeyError):
        return None
    model = last / "pretrained_model"
    if not (model / "config.json").is_file() or not (model / "train_config.json").is_file():
        return None
    return model, int(step)


_TRACKER = re.compile(r"\bstep:(\S+) smpl:\S+ ep:\S+ epch:([\d.]+) (.*)$")
_METRIC = re.compile(r"(\w+):(-?[\d.]+(?:e-?\d+)?)")
_TQDM = re.compile(r"Training:.*?\|\s*(\d+)/(\d+)")
_SESSION = re.compile(r"^\[sata benchmark\] session start_step=(\d+) log_freq=(\d+)")


def parse_loss(log_text: str) -> dict:
    """The loss curve of a ``train.log``: LeRobot's tracker lines (every ``log_freq`` steps, averaged over
    them), their steps counted from the session markers this module writes (LeRobot prints steps as 1K)."""
    points: dict[int, dict] = {}
    start, freq, i = 0, 1, 0
    for line in log_text.splitlines():
        if m := _SESSION.match(line):
            start, freq, i = int(m[1]), int(m[2]), 0
            continue
        m = _TRACKER.search(line)
        if not m:
            continue
        i += 1
        metrics = {k: float(v) for k, v in _METRIC.findall(m[3])}
        if "loss" in metrics:
            points[start + i * freq] = {"epoch": float(m[2]), **metrics}
    steps = sorted(points)
    keys = sorted({k for p in points.values() for k in p})
    return {"steps": steps, **{k: [points[s].get(k) for s in steps] for k in keys}}


def _prune_checkpoints(train_dir: Path) -> None:
    """Keeps only the checkpoint ``last`` points to (the intermediate ones were resume points)."""
    ckpts = train_dir / "checkpoints"
    last = (ckpts / "last").resolve()
    for d in ckpts.iterdir():
        if d.name != "last" and d.resolve() != last and d.is_dir():
            shutil.rmtree(d)


def train_run(rdir: Path, config: dict, on_step: Callable[[int], None] | None = None) -> dict:
    """Trains (or resumes, or finds finished) the run in ``rdir``; returns {step, wall_s, resumed}."""
    import os

    train_dir, log_path = rdir / "train", rdir / "train.log"
    steps = config["steps"]
    have = last_checkpoint(train_dir) if train_dir.exists() else None
    if have and have[1] >= steps:
        return {"step": have[1], "wall_s": 0.0, "resumed": False, "trained_steps": 0}
    if have:
        cmd = [*lerobot_train_executable(), "--resume=true", f"--config_path={have[0] / 'train_config.json'}"]
        start = have[1]
    else:
        if train_dir.exists():  # interrupted before its first checkpoint: start again
            shutil.rmtree(train_dir)
        cmd = train_command(config, train_dir)
        start = 0
    log_freq = max(1, steps // 100)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONUNBUFFERED": "1"}
    if config.get("train_threads"):
        # One thread by default: on a 2-core machine shared with other processes, torch's 2 OpenMP threads
        # fight them (measured: 7.0 s a step at batch 32 against 0.45 s with one thread, load 3.8).
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(config["train_threads"])
    src = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t0 = time.perf_counter()
    with open(log_path, "a", buffering=1) as log:  # line-buffered: a killed run keeps its log
        log.write(f"[sata benchmark] session start_step={start} log_freq={log_freq}\n")
        log.write(f"[sata benchmark] command: {' '.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                bufsize=1)  # fmt: skip
        last_logged = -1
        try:
            for line in proc.stdout:  # text mode: tqdm's \r redraws arrive as lines
                m = _TQDM.search(line)
                if m:
                    done = start + int(m[1])
                    if on_step:
                        on_step(done)
                    keep = _TRACKER.search(line) or done - last_logged >= max(1, steps // 20) or done == steps
                    if not keep:
                        continue  # keep one tqdm redraw in 20, and every line with LeRobot's metrics
                    last_logged = done
                log.write(line if line.endswith("\n") else line + "\n")
            rc = proc.wait()
        except BaseException:
            proc.terminate()
            proc.wait(timeout=30)
            raise
    if rc != 0:
        raise RuntimeError(f"lerobot-train failed (exit {rc}); see {log_path}")
    have = last_checkpoint(train_dir)
    if not have or have[1] < steps:
        raise RuntimeError(f"lerobot-train finished without a checkpoint at step {steps}; see {log_path}")
    if not config.get("keep_checkpoints"):
        _prune_checkpoints(train_dir)
    return {"step": have[1], "wall_s": time.perf_counter() - t0, "resumed": start > 0,
            "trained_steps": steps - start}  # fmt: skip


# ------------------------------------------------------------------------------------------------
# progress


def _hms(s: float) -> str:
    if s != s or s == math.inf:
        return "?"
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


@dataclass
class Estimator:
    """Time estimates, first from priors measured on the 2-core development machine, then from this run."""

    step_s: float = 1.1  # one cpu-preset step at batch 64 on one thread, data loading included (0.45 s at 32)
    train_startup_s: float = 16.0  # lerobot-train's imports, dataset and policy creation
    eval_episode_s: float = 3.0  # a failing 8 s episode: 240 control steps with both cameras, policy calls
    eval_startup_s: float = 8.0
    demo_s: float = 2.0  # one expert demonstration recorded (5 per LeRobot writer session)
    measured: dict = field(default_factory=lambda: {"step": [], "eval": [], "demo": []})

    def note(self, kind: str, per_unit_s: float) -> None:
        self.measured[kind].append(per_unit_s)
        avg = sum(self.measured[kind]) / len(self.measured[kind])
        setattr(self, {"step": "step_s", "eval": "eval_episode_s", "demo": "demo_s"}[kind], avg)

    def run_s(self, steps: int, batch: int, episodes: int) -> float:
        return (self.train_startup_s + steps * self.step_s * max(batch, 8) / 64 + self.eval_startup_s
                + episodes * self.eval_episode_s)  # fmt: skip


class Progress:
    """Which run, k of n, elapsed and ETA, printed as the benchmark goes (one line per phase, and every
    ``every_s`` seconds during training)."""

    def __init__(self, total: int, print_fn: Callable[[str], None] = print, every_s: float = 15.0,
                 budget_s: float | None = None):  # fmt: skip
        self.total, self.print, self.every_s, self.budget_s = total, print_fn, every_s, budget_s
        self.t0 = time.perf_counter()
        self.k = 0
        self.remaining_s = math.nan
        self._last = 0.0

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0

    def say(self, what: str, key: str | None = None, force: bool = True) -> None:
        now = time.perf_counter()
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        head = f"[{self.k}/{self.total} {key}]" if key else "[benchmark]"
        eta = f"ETA {_hms(self.remaining_s)}"
        if self.budget_s:
            eta += f" (budget {_hms(self.budget_s)}, {_hms(self.budget_s - self.elapsed_s)} left)"
        self.print(f"{head} {what} | elapsed {_hms(self.elapsed_s)} | {eta}")


# ------------------------------------------------------------------------------------------------
# the benchmark


def run_benchmark(
    out: str | Path,
    preset: str | Preset = "cpu",
    *,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    demos: int | None = None,
    epochs: float | None = None,
    steps: int | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
    eval_episodes: int | None = None,
    device: str | None = None,
    experiment: str = "main",
    transfer_shift_m: float = 0.08,
    eval_env_overrides: dict | None = None,
    policy_overrides: dict | None = None,
    n_videos: int | None = None,
    eval_workers: int = 1,
    train_threads: int | None = 1,
    only: Sequence[str] | None = None,
    shard: str | None = None,
    overwrite: bool = False,
    reevaluate: bool = False,
    collect_only: bool = False,
    build_tables: bool = True,
    print_fn: Callable[[str], None] = print,
    budget_s: float | None = None,
) -> dict:
    """Runs (or resumes) a benchmark into ``out``; returns {runs: [{key, dir, status, ...}], tables: ...}."""
    with _terminate_on_sigterm():
        return _run_benchmark(out, preset, tasks=tasks, methods=methods, seeds=seeds, demos=demos, epochs=epochs,
                              steps=steps, batch_size=batch_size, lr=lr, eval_episodes=eval_episodes, device=device,
                              experiment=experiment, transfer_shift_m=transfer_shift_m,
                              eval_env_overrides=eval_env_overrides, policy_overrides=policy_overrides,
                              n_videos=n_videos, eval_workers=eval_workers, train_threads=train_threads,
                              only=only, shard=shard,
                              overwrite=overwrite, reevaluate=reevaluate, collect_only=collect_only,
                              build_tables=build_tables,
                              print_fn=print_fn,
                              budget_s=budget_s)  # fmt: skip


def _run_benchmark(out, preset, *, tasks, methods, seeds, demos, epochs, steps, batch_size, lr, eval_episodes,
                   device, experiment, transfer_shift_m, eval_env_overrides, policy_overrides, n_videos,
                   eval_workers, train_threads, only, shard, overwrite, reevaluate, collect_only, build_tables,
                   print_fn, budget_s) -> dict:  # fmt: skip
    from sata.eval.rollout import evaluate, format_summary

    p = PRESETS[preset] if isinstance(preset, str) else preset
    demos = p.demos if demos is None else demos
    if steps is None and epochs is None:
        steps, epochs = p.steps, p.epochs
    batch_size = batch_size or p.batch_size
    lr = p.lr if lr is None else lr
    eval_episodes = p.eval_episodes if eval_episodes is None else eval_episodes
    device = device or p.device
    n_videos = p.n_videos if n_videos is None else n_videos
    out = Path(out)
    runs = select(plan(p, tasks, methods, seeds, experiment), only, shard)
    prog = Progress(len(runs), print_fn, budget_s=budget_s)
    est = Estimator()
    if p.size != "cpu":
        est.step_s = math.nan  # no prior for other sizes; measured after the first run
    recipe = f"{epochs:g} epochs" if steps is None else f"{steps} steps"
    print_fn(f"[benchmark] preset {p.name!r}: {len(runs)} runs, {demos} demonstrations per task, {recipe} at "
             f"batch {batch_size}, Adam lr {lr:g}, {eval_episodes} evaluation episodes, size {p.size!r}, "
             f"device {device}; results in {out}")  # fmt: skip
    if p.scaled_down:
        print_fn(f"[benchmark] scaled down from the paper's recipe: {p.scaled_down}")
    changed = {k: v for k, v, d in (("demos", demos, p.demos), ("epochs", epochs if steps is None else p.epochs,
               p.epochs), ("steps", steps, p.steps),
               ("batch_size", batch_size, p.batch_size), ("lr", lr, p.lr), ("eval_episodes", eval_episodes,
               p.eval_episodes), ("device", device, p.device)) if v != d}  # fmt: skip
    if changed or eval_env_overrides or policy_overrides:
        extra = f", evaluation env {eval_env_overrides}" if eval_env_overrides else ""
        extra += f", policy {policy_overrides}" if policy_overrides else ""
        print_fn(f"[benchmark] changed from the preset: {changed}{extra}")

    def remaining(from_index: int, datasets_left: int) -> float:
        n = len(runs) - from_index
        frames = [d["frames"] for d in datasets.values()] or [demos * 70]  # ~70 frames a demonstration
        guess_steps = steps or steps_for(epochs, sum(frames) / len(frames), batch_size)
        return datasets_left * demos * est.demo_s + n * est.run_s(guess_steps, batch_size, eval_episodes)

    # Datasets first: every run of a task shares them.
    datasets: dict[tuple, dict] = {}
    needed: list[tuple] = []
    for spec in runs:
        regions = transfer_regions(spec.task, transfer_shift_m) if spec.experiment == "transfer" else (None, None)
        k = (spec.task, json.dumps(regions[0], sort_keys=True))
        if k not in needed:
            needed.append(k)
    for i, (task, ov) in enumerate(needed):
        overrides = json.loads(ov)
        expert = expert_for(p, task)
        collect_overrides = {**(overrides or {}), **({"privileged_state": True} if p.privileged_state else {})}
        if p.hold_after_success_s:
            collect_overrides["hold_after_success_s"] = p.hold_after_success_s
        root = dataset_dir(out, task, overrides, expert, p.privileged_state, p.hold_after_success_s)
        prog.remaining_s = remaining(0, len(needed) - i)
        prog.say(f"demonstrations: {demos} of {task} into {root}" + (f" (env {overrides})" if overrides else ""))
        t0 = time.perf_counter()
        from sata.data.collect import load_collection_metadata

        before = len(load_collection_metadata(root)["episodes"]) if (root / "meta/sata.json").exists() else 0
        datasets[(task, ov)] = ensure_dataset(task, demos, root, collect_overrides or None, expert=expert)
        if demos > before:
            est.note("demo", (time.perf_counter() - t0) / (demos - before))
        prog.say(f"demonstrations ready: {len(datasets[(task, ov)]['episodes'])} episodes, "
                 f"{datasets[(task, ov)]['frames']} frames ({_hms(time.perf_counter() - t0)})")  # fmt: skip

    if collect_only:
        return {"out": str(out), "preset": p.name, "datasets": list(datasets.values()), "runs": []}
    results = []
    for index, spec in enumerate(runs):
        prog.k = index + 1
        rdir = run_dir(out, spec)
        if spec.experiment == "transfer":
            source, target = transfer_regions(spec.task, transfer_shift_m)
            ev_target = {**(eval_env_overrides or {}), **target}
            ev_source = {**(eval_env_overrides or {}), **source}
        else:
            source, ev_target, ev_source = None, dict(eval_env_overrides or {}), None
        data = datasets[(spec.task, json.dumps(source, sort_keys=True))]
        config = resolve_config(spec, p, data, demos=demos, epochs=epochs, steps=steps, batch_size=batch_size,
                                lr=lr, device=device, eval_episodes=eval_episodes, collect_env_overrides=source,
                                eval_env_overrides=ev_target, eval_source_env_overrides=ev_source,
                                policy_overrides=policy_overrides, n_videos=n_videos)  # fmt: skip
        config["dataset_all_episodes"] = data["all_episodes"]
        config["train_threads"] = train_threads
        config["train_command"] = train_command(config, rdir / "train")
        prog.remaining_s = remaining(index, 0)
        status = _prepare(rdir, config, overwrite, reevaluate)
        if status == "done":
            prog.say("finished earlier (eval.json present, same configuration): skipped", spec.key)
            results.append({"key": spec.key, "dir": str(rdir), "status": "skipped"})
            continue
        atomic_write_json(rdir / "config.json", config)

        first: list[tuple[float, int]] = []

        def on_step(done: int, _spec=spec, _cfg=config, _index=index, _first=first) -> None:
            # The step time of this run so far replaces the estimate (the machine's load changes).
            now, scale = time.perf_counter(), max(_cfg["batch_size"], 8) / 64
            if not _first or (done <= 2 and done > _first[0][1]):  # the first steps carry warm-up costs
                _first[:] = [(now, done)]
            elif done >= _first[0][1] + 3:
                est.step_s = (now - _first[0][0]) / (done - _first[0][1]) / scale
            rest = remaining(_index, 0) - est.train_startup_s - done * est.step_s * scale
            prog.remaining_s = max(rest, 0.0)
            prog.say(f"training {done}/{_cfg['steps']} steps", _spec.key, force=False)

        prog.say(f"training {config['method']} on {config['task']}: {config['steps']} steps at batch "
                 f"{config['batch_size']} ({config['epochs']:g} epochs of {data['frames']} frames)",
                 spec.key)  # fmt: skip
        info = train_run(rdir, config, on_step)
        if info["trained_steps"]:
            est.note("step", max(0.01, info["wall_s"] - est.train_startup_s) / info["trained_steps"]
                     * 64 / max(config["batch_size"], 8))  # fmt: skip
        loss = parse_loss((rdir / "train.log").read_text())
        atomic_write_json(rdir / "loss.json", {"key": spec.key, **loss})
        model, step = last_checkpoint(rdir / "train")
        prog.remaining_s = remaining(index, 0) - est.run_s(config["steps"], batch_size, 0) + est.eval_startup_s
        prog.say(f"trained ({_hms(info['wall_s'])}); evaluating {eval_episodes} episodes", spec.key)
        evals = [("eval.json", ev_target)] + ([("eval_source.json", ev_source)] if ev_source is not None else [])
        for name, overrides in evals:
            t0 = time.perf_counter()
            result = evaluate(model, spec.task, eval_episodes, workers=eval_workers, device=device,
                              video_dir=rdir / "videos" if n_videos else None, n_videos=n_videos,
                              env_overrides=overrides or None, inference=config["inference"] or None)  # fmt: skip
            result.update({"key": spec.key, "experiment": spec.experiment, "method": spec.method,
                           "seed": spec.seed, "train_step": step, "region": name[:-5]})  # fmt: skip
            est.note("eval", (time.perf_counter() - t0) / max(1, eval_episodes))
            atomic_write_json(rdir / name, result)
            prog.say(f"{name}: {format_summary(result)}", spec.key)
        results.append({"key": spec.key, "dir": str(rdir), "status": "ran", "train_wall_s": info["wall_s"]})
    prog.remaining_s = 0.0
    prog.say(f"all {len(runs)} runs finished")
    summary = {"out": str(out), "preset": p.name, "runs": results, "wall_s": prog.elapsed_s}
    if build_tables:
        from sata.experiments import tables

        summary["tables"] = tables.build(out)
        print_fn(f"[benchmark] tables and plots in {out / 'tables'}")
    return summary


@contextlib.contextmanager
def _terminate_on_sigterm():
    """While inside, SIGTERM raises SystemExit, so that a running lerobot-train is terminated with the
    benchmark; the previous handler is restored after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _prepare(rdir: Path, config: dict, overwrite: bool, reevaluate: bool = False) -> str:
    """'done' if the run is finished with this configuration; otherwise gets the folder ready to (re)run:
    a different training configuration is an error (or, with ``overwrite``, deleted); a different evaluation
    configuration, or ``reevaluate``, drops the old evaluation (the trained checkpoint is kept and reused)."""
    path = rdir / "config.json"
    if not path.exists():
        if rdir.exists() and any(rdir.iterdir()) and not overwrite:
            raise RunConfigMismatchError(f"{rdir} is not empty and has no config.json; use --overwrite")
        if rdir.exists() and overwrite:
            shutil.rmtree(rdir)
        rdir.mkdir(parents=True, exist_ok=True)
        return "new"
    old = json.loads(path.read_text())
    if diff := _diff(old, config, TRAIN_KEYS):
        if not overwrite:
            raise RunConfigMismatchError(
                f"{rdir} holds a run with a different training configuration ({', '.join(diff)} differ); use "
                "another --out, delete the folder, or pass --overwrite"
            )
        shutil.rmtree(rdir)
        rdir.mkdir(parents=True)
        return "new"
    if reevaluate or _diff(old, config, EVAL_KEYS):
        for name in ("eval.json", "eval_source.json"):
            (rdir / name).unlink(missing_ok=True)
        shutil.rmtree(rdir / "videos", ignore_errors=True)
    done = (rdir / "eval.json").exists() and (config["eval_source_env_overrides"] is None
                                               or (rdir / "eval_source.json").exists())  # fmt: skip
    return "done" if done else "resume"


# ------------------------------------------------------------------------------------------------
# sata demo

DEMO_BUDGET_S = 15 * 60


def run_demo(out: str | Path, print_fn: Callable[[str], None] = print, **overrides) -> dict:
    """The ``demo`` preset end to end on usb_insert (collect, train sata and vision_only, evaluate, video),
    then the results table; fits 15 minutes on two CPU cores (docs/experiments.md has the measured times)."""
    from sata.experiments import tables

    t0 = time.perf_counter()
    print_fn(f"[demo] SaTA in {DEMO_BUDGET_S // 60} minutes: collect expert demonstrations of usb_insert, train "
             "`sata` and `vision_only` through lerobot-train, evaluate both in simulation, write a video.")  # fmt: skip
    summary = run_benchmark(out, "demo", print_fn=print_fn, budget_s=DEMO_BUDGET_S, **overrides)
    runs = tables.load_runs(out)
    md, _, _ = tables.table1(runs)
    print_fn("\n" + md)
    videos = sorted(str(p) for p in Path(out).glob("runs/*/*/seed*/videos/*.mp4"))
    for v in videos:
        print_fn(f"[demo] video: {v}")
    print_fn(f"[demo] done in {_hms(time.perf_counter() - t0)}; tables and plots in {Path(out) / 'tables'}. "
             "With this little data and training the numbers show the pipeline working, not the paper's "
             "result.")  # fmt: skip
    summary["videos"] = videos
    return summary
