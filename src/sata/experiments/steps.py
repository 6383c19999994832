"""One run's steps of the benchmark: collect a task's demonstrations, prepare a run's folder, train it through
``lerobot-train`` (one process, or ``train_processes`` data-parallel ones through ``accelerate launch``),
evaluate it. Each step is a plain function of a ``BenchmarkConfig`` and files under ``out``, so any executor
(``sata.experiments.executors``) can run it anywhere that sees the same folder.

Each run owns one folder ``<out>/runs/<task>/<method>/seed<k>/`` (``<out>/transfer/...`` for the transfer
experiment) with:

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
without one, restarts from scratch.

Data-parallel training (``train_processes`` N > 1): ``accelerate launch --multi_gpu --num_processes N`` of the
same entry point; LeRobot's ``train`` makes its ``Accelerator`` (on CPU: N processes over gloo, since
``--policy.device=cpu`` forces ``cpu=True``). ``batch_size`` stays the effective batch: each process takes
``batch_size / N`` samples a step, so the steps, epochs and learning rate are those of one process at the same
batch.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sata.experiments.plan import FORMAT, BenchmarkConfig, DatasetJob, Preset, RunEnvs, RunSpec, run_dir, run_envs
from sata.experiments.progress import _hms
from sata.utils.io import atomic_write_json

# ------------------------------------------------------------------------------------------------
# collect


def ensure_dataset(task: str, demos: int, root: Path, env_overrides: dict | None = None,
                   progress: bool = True, expert: str = "privileged", workers: int = 1) -> dict:  # fmt: skip
    """Collects (or resumes, or reuses) ``demos`` demonstrations, with ``workers`` processes; returns the
    episodes and frames to train on (the first ``demos`` episodes when the folder holds more)."""
    from sata.data.collect import collect, load_collection_metadata

    root = Path(root)
    have = load_collection_metadata(root)["episodes"] if (root / "meta/sata.json").exists() else []
    if len(have) < demos:
        collect(task, demos, root, env_overrides=env_overrides, progress=progress, commit_every=5, expert=expert,
                workers=workers)  # fmt: skip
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
              "batch_size", "lr", "device", "dataset", "collect_env_overrides", "policy_overrides",
              "train_processes")  # fmt: skip
"""Keys whose change invalidates the training (the run must be redone)."""
KEY_DEFAULTS = {"train_processes": 1, "select_episodes": 0, "select_last": 4}
"""The value of a key in run folders written before the key existed."""
EVAL_KEYS = ("eval_episodes", "eval_env_overrides", "eval_source_env_overrides", "n_videos", "inference",
             "select_episodes", "select_last")  # fmt: skip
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
        "select_episodes": preset.select_episodes,
        "select_last": preset.select_last,
        "git_commit": git_commit(),
    }


def _diff(a: dict, b: dict, keys: Sequence[str]) -> list[str]:
    def value(d: dict, k: str):
        return json.loads(json.dumps(d.get(k, KEY_DEFAULTS.get(k))))

    return [k for k in keys if value(a, k) != value(b, k)]


class RunConfigMismatchError(RuntimeError):
    """A run folder holds a run with a different training configuration."""


def prepare_folder(rdir: Path, config: dict, overwrite: bool, reevaluate: bool = False) -> str:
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
        for name in ("eval.json", "eval_source.json"):  # with the episodes an interrupted evaluation kept
            (rdir / name).unlink(missing_ok=True)
            (rdir / f"{name}.episodes.jsonl").unlink(missing_ok=True)
        shutil.rmtree(rdir / "videos", ignore_errors=True)
        # A checkpoint choice is redone too (among the checkpoints still there: the chosen and the last).
        shutil.rmtree(rdir / "selection", ignore_errors=True)
    done = (rdir / "eval.json").exists() and (config["eval_source_env_overrides"] is None
                                               or (rdir / "eval_source.json").exists())  # fmt: skip
    return "done" if done else "resume"


# ------------------------------------------------------------------------------------------------
# training through lerobot-train


def lerobot_train_executable() -> list[str]:
    """``lerobot-train`` (its ``main``) with the action-chunk loading fix of ``sata.experiments.train_entry``."""
    return [sys.executable, "-m", "sata.experiments.train_entry"]


def train_launcher(processes: int = 1) -> list[str]:
    """``lerobot_train_executable()`` for one process; for N, the same module under ``accelerate launch``:
    torchrun starts N ranks on this machine (``--multi_gpu`` is accelerate's name for that launcher; with
    ``--policy.device=cpu`` LeRobot's Accelerator runs them on the CPU over gloo), on a free port so that
    several trainings can share a machine."""
    if processes <= 1:
        return lerobot_train_executable()
    return [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", f"--num_processes={processes}",
            "--num_machines=1", "--mixed_precision=no", "--dynamo_backend=no", "--main_process_port=0",
            "-m", "sata.experiments.train_entry"]  # fmt: skip


def train_command(config: dict, out_dir: Path) -> list[str]:
    """The ``lerobot-train`` command line of a run (a fresh start)."""
    steps = config["steps"]
    save_freq = max(1, math.ceil(steps / max(1, config["checkpoints"])))
    log_freq = max(1, steps // 100)
    data = config["dataset"]
    processes = config.get("train_processes", 1)
    cmd = [
        *train_launcher(processes),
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
        f"--batch_size={config['batch_size'] // processes}",  # per process; the effective batch is the config's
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
    """(pretrained_model dir, step) of the run's newest intact checkpoint (``sata.utils.checkpoints``:
    complete, and unchanged since it was written), or None."""
    from sata.utils.checkpoints import checkpoint_step, resume_point

    point, _ = resume_point(train_dir / "checkpoints")
    if point is None:
        return None
    return point / "pretrained_model", checkpoint_step(point)


def _prepare_resume(train_dir: Path, log: Callable[[str], None]) -> tuple[Path, int] | None:
    """Sets aside the checkpoints newer than the newest intact one (``<step>.damaged``), removes half-written
    ones (``<step>.partial``), and points ``last`` at the intact one, so the run resumes from it. Returns
    ``last_checkpoint``'s answer for it."""
    from sata.utils.checkpoints import PARTIAL_SUFFIX, checkpoint_step, point_last_at, resume_point, set_aside

    ckpts = train_dir / "checkpoints"
    for p in ckpts.glob(f"*{PARTIAL_SUFFIX}"):
        shutil.rmtree(p, ignore_errors=True)
    point, damaged = resume_point(ckpts)
    for p, problems in damaged.items():
        if p.exists() and p.name.isdigit():
            log(f"checkpoint {p} is damaged ({'; '.join(problems)}); set aside as {set_aside(p).name}")
    if point is None:
        return None
    if (ckpts / "last").resolve() != point.resolve():
        point_last_at(point)
    return point / "pretrained_model", checkpoint_step(point)


_TRACKER = re.compile(r"\bstep:(\S+) smpl:\S+ ep:\S+ epch:([\d.]+) (.*)$")
_METRIC = re.compile(r"(\w+):(-?[\d.]+(?:e-?\d+)?)")
_TQDM = re.compile(r"Training:.*?\|\s*(\d+)/(\d+)")
_SESSION = re.compile(r"^\[sata benchmark\] session start_step=(\d+) log_freq=(\d+)")


def parse_loss(log_text: str) -> dict:
    """The loss curve of a ``train.log``: LeRobot's tracker lines (at every step divisible by ``log_freq``,
    averaged over the steps since the last), their steps counted from the session markers this module writes
    (LeRobot prints steps as 1K). A session resumed at ``start`` logs first at the next multiple of ``log_freq``
    after it (lerobot-train: ``step % log_freq == 0``), which is not ``start + log_freq`` unless ``start`` is a
    multiple too."""
    points: dict[int, dict] = {}
    first, freq, i = 1, 1, 0
    for line in log_text.splitlines():
        if m := _SESSION.match(line):
            start, freq, i = int(m[1]), int(m[2]), 0
            first = (start // freq + 1) * freq  # the first step > start with step % freq == 0
            continue
        m = _TRACKER.search(line)
        if not m:
            continue
        metrics = {k: float(v) for k, v in _METRIC.findall(m[3])}
        if "loss" in metrics:
            points[first + i * freq] = {"epoch": float(m[2]), **metrics}
        i += 1
    steps = sorted(points)
    keys = sorted({k for p in points.values() for k in p})
    return {"steps": steps, **{k: [points[s].get(k) for s in steps] for k in keys}}


def _prune_checkpoints(train_dir: Path, keep: Sequence[int] = ()) -> None:
    """Keeps only the checkpoint ``last`` points to (the intermediate ones were resume points) and those of the
    steps in ``keep``."""
    ckpts = train_dir / "checkpoints"
    last = (ckpts / "last").resolve()
    for d in ckpts.iterdir():
        if d.name != "last" and d.resolve() != last and d.is_dir() and not (d.name.isdigit() and int(d.name) in keep):
            shutil.rmtree(d)


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` asking Linux to SIGTERM the child when its parent dies (PR_SET_PDEATHSIG), so that a
    benchmark killed hard, or a Ray worker killed with its driver, leaves no training running on its run
    folder; None elsewhere. libc is loaded here, in the parent: the child only calls it."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    import signal

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    return lambda: prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG


def train_run(rdir: Path, config: dict, on_step: Callable[[int], None] | None = None) -> dict:
    """Trains (or resumes, or finds finished) the run in ``rdir``; returns {step, wall_s, resumed}."""
    import os

    train_dir, log_path = rdir / "train", rdir / "train.log"
    steps = config["steps"]
    notes = []
    have = _prepare_resume(train_dir, notes.append) if train_dir.exists() else None
    if have and have[1] >= steps:
        return {"step": have[1], "wall_s": 0.0, "resumed": False, "trained_steps": 0}
    if have:
        # --output_dir: the run's folder as it is now (train_config.json records where it was first written).
        cmd = [*train_launcher(config.get("train_processes", 1)), "--resume=true",
               f"--config_path={have[0] / 'train_config.json'}", f"--output_dir={train_dir.resolve()}"]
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
        for note in notes:
            log.write(f"[sata benchmark] {note}\n")
        log.write(f"[sata benchmark] session start_step={start} log_freq={log_freq}\n")
        log.write(f"[sata benchmark] command: {' '.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                bufsize=1, preexec_fn=_die_with_parent())  # fmt: skip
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
    if not config.get("keep_checkpoints") and not config.get("select_episodes"):  # selection prunes after its choice
        _prune_checkpoints(train_dir)
    return {"step": have[1], "wall_s": time.perf_counter() - t0, "resumed": start > 0,
            "trained_steps": steps - start}  # fmt: skip




# ------------------------------------------------------------------------------------------------
# the steps, as executors call them

Say = Callable[[str], None]


def collect_dataset(cfg: BenchmarkConfig, job: DatasetJob, say: Say = print) -> dict:
    """Collects (or resumes, or reuses) ``job``'s demonstrations; returns ``ensure_dataset``'s description of
    them, with ``wall_s`` and ``new_demos`` (how many were recorded now) for the time estimates."""
    from sata.data.collect import load_collection_metadata

    root = job.root
    say(f"demonstrations: {cfg.demos} of {job.task} into {root}" + (f" (env {job.region})" if job.region else ""))
    t0 = time.perf_counter()
    before = len(load_collection_metadata(root)["episodes"]) if (root / "meta/sata.json").exists() else 0
    data = ensure_dataset(job.task, cfg.demos, root, job.collect_overrides, expert=job.expert,
                          workers=cfg.preset.collect_workers)  # fmt: skip
    wall = time.perf_counter() - t0
    say(f"demonstrations ready: {len(data['episodes'])} episodes, {data['frames']} frames ({_hms(wall)})")
    return {**data, "wall_s": wall, "new_demos": max(0, cfg.demos - before)}


@dataclass(frozen=True)
class RunJob:
    """A run whose folder is prepared: its place in the benchmark, spec, folder, resolved configuration."""

    index: int  # 1-based position among the selected runs (the k of "k/n")
    spec: RunSpec
    rdir: Path
    config: dict
    envs: RunEnvs
    done: bool  # finished earlier with the same configuration: nothing to do


def policy_overrides(cfg: BenchmarkConfig, method: str) -> dict | None:
    """The extra ``--policy.KEY=VALUE`` of a method's runs: the preset's for that method, then the benchmark's."""
    merged = {**cfg.preset.method_policy_overrides.get(method, {}), **(cfg.policy_overrides or {})}
    return merged or None


def prepare_run(cfg: BenchmarkConfig, spec: RunSpec, index: int, data: dict) -> RunJob:
    """Resolves the run's configuration against its dataset and prepares its folder (``prepare_folder``);
    writes ``config.json`` unless the run is finished."""
    rdir = run_dir(cfg.out, spec)
    envs = run_envs(cfg, spec)
    config = resolve_config(spec, cfg.preset, data, demos=cfg.demos, epochs=cfg.epochs, steps=cfg.steps,
                            batch_size=cfg.batch_size, lr=cfg.lr, device=cfg.device,
                            eval_episodes=cfg.eval_episodes, collect_env_overrides=envs.source,
                            eval_env_overrides=envs.target, eval_source_env_overrides=envs.source_eval,
                            policy_overrides=policy_overrides(cfg, spec.method), n_videos=cfg.n_videos)  # fmt: skip
    config["dataset_all_episodes"] = data["all_episodes"]
    config["train_threads"] = cfg.train_threads
    config["train_processes"] = cfg.train_processes
    config["train_command"] = train_command(config, rdir / "train")
    done = prepare_folder(rdir, config, cfg.overwrite, cfg.reevaluate) == "done"
    if not done:
        atomic_write_json(rdir / "config.json", config)
    return RunJob(index, spec, rdir, config, envs, done)


def train_step(job: RunJob, on_step: Callable[[int], None] | None = None) -> dict:
    """Trains (or resumes) the run, writes ``loss.json``; returns ``train_run``'s result with the checkpoint's
    ``model`` folder and ``train_step``."""
    info = train_run(job.rdir, job.config, on_step)
    loss = parse_loss((job.rdir / "train.log").read_text())
    atomic_write_json(job.rdir / "loss.json", {"key": job.spec.key, **loss})
    model, step = last_checkpoint(job.rdir / "train")
    return {**info, "model": str(model), "train_step": step}


def evaluate_step(job: RunJob, model: str | Path, train_step: int, workers: int = 1, say: Say = print) -> list[dict]:
    """Evaluates the checkpoint in the run's target region (``eval.json``) and, in the transfer experiment, in
    its source region (``eval_source.json``); returns [{name, wall_s, summary}] of each."""
    from sata.eval.progress import progress_path_for
    from sata.eval.rollout import evaluate, format_summary

    config, spec = job.config, job.spec
    evals = [("eval.json", job.envs.target)]
    evals += [("eval_source.json", job.envs.source_eval)] if job.envs.source_eval is not None else []
    done = []
    selected, select_t0 = None, time.perf_counter()
    if config.get("select_episodes"):  # the checkpoint is chosen by validation rollouts, then evaluated
        selected = select_step(job, workers, say)
        model, train_step = selected["model"], selected["step"]
    for name, overrides in evals:
        from_selection = selected is not None and name == "eval.json"  # its test rollouts on evaluation seeds
        t0 = select_t0 if from_selection else time.perf_counter()  # wall_s of eval.json includes the choice
        progress = progress_path_for(job.rdir / name)  # an interrupted evaluation resumes from its episodes
        if from_selection:
            result = dict(selected["test"])
        else:
            result = evaluate(model, spec.task, config["eval_episodes"], workers=workers, device=config["device"],
                              video_dir=job.rdir / "videos" if config["n_videos"] else None,
                              n_videos=config["n_videos"], env_overrides=overrides or None,
                              inference=config["inference"] or None, progress_path=progress)  # fmt: skip
        result.update({"key": spec.key, "experiment": spec.experiment, "method": spec.method, "seed": spec.seed,
                       "train_step": train_step, "region": name[:-5]})  # fmt: skip
        if selected is not None:
            result["checkpoint"] = {"chosen_by": "validation rollouts (selection/select.json)",
                                    "rule": selected["report"]["rule"], "step": train_step,
                                    "candidates": [r["step"] for r in selected["report"]["validation"]]}  # fmt: skip
        atomic_write_json(job.rdir / name, result)
        progress.unlink(missing_ok=True)
        summary = format_summary(result)
        say(f"{name}: {summary}")
        done.append({"name": name, "wall_s": time.perf_counter() - t0, "summary": summary})
    return done


def select_step(job: RunJob, workers: int = 1, say: Say = print) -> dict:
    """``sata select`` on the run's last ``select_last`` intact checkpoints (validation seeds; the chosen one
    then on the evaluation seeds), into ``<run>/selection/``; afterwards only the chosen and the last checkpoint
    are kept (unless the preset keeps all). Returns {model, step, test (its rollout result), report}."""
    from sata.eval.select import run_checkpoints, select_checkpoint

    config, train_dir = job.config, job.rdir / "train"
    candidates = [step for step, _ in run_checkpoints(train_dir)][-int(config.get("select_last", 4)):]
    say(f"choosing the checkpoint by rollouts: steps {', '.join(map(str, candidates))}, "
        f"{config['select_episodes']} validation episodes each")  # fmt: skip
    report = select_checkpoint(train_dir, job.spec.task, job.rdir / "selection",
                               validation_episodes=config["select_episodes"], test_episodes=config["eval_episodes"],
                               steps=candidates, inference=config["inference"] or None,
                               env_overrides=job.envs.target or None, workers=workers, device=config["device"],
                               print_fn=say, video_dir=job.rdir / "videos" if config["n_videos"] else None,
                               n_videos=config["n_videos"])  # fmt: skip
    step = report["chosen_step"]
    model = dict(run_checkpoints(train_dir, [step]))[step]
    if not config.get("keep_checkpoints"):
        _prune_checkpoints(train_dir, keep=[step])
    test = json.loads((job.rdir / "selection" / report["test_source"]).read_text())
    return {"model": model, "step": step, "test": test, "report": report}
