"""The paper's experimental protocol ("Experimental Setup": 200 demonstrations per task, 20 epochs at batch 64,
Adam at 1e-4, 3 seeds; Tables I and II) as independent, restartable runs, and ``sata demo``.

The benchmark is three parts, each its own module:

- the planner, ``sata.experiments.plan``: presets, ``BenchmarkConfig`` (the typed configuration of a
  benchmark), the runs ``(task, method, seed)`` and the datasets they need;
- one run's steps, ``sata.experiments.steps``: collect, prepare the run folder, train through
  ``lerobot-train`` (or N data-parallel processes through ``accelerate launch``), evaluate; the layout of a
  run folder and its resume are described there;
- the executors, ``sata.experiments.executors``: ``local`` (one step after another, here) and ``ray`` (every
  step a Ray task, on a local instance or a cluster).

This module ties them together (``run_benchmark``, ``execute``) and keeps the names the rest of the package and
its users import from it.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path

from sata.experiments.executors import Executor, make_executor
from sata.experiments.plan import (  # noqa: F401  (the protocol's public names)
    ABLATION_METHODS,
    ABLATION_TASK,
    EXPERIMENTS,
    FORMAT,
    MAIN_METHODS,
    PRESETS,
    TRANSFER_METHODS,
    BenchmarkConfig,
    Preset,
    RunSpec,
    check_names,
    dataset_dir,
    expert_for,
    known_tasks,
    plan,
    preset_named,
    run_dir,
    select,
    transfer_regions,
)
from sata.experiments.progress import Estimator, Progress, _hms
from sata.experiments.steps import (  # noqa: F401
    EVAL_KEYS,
    TRAIN_KEYS,
    RunConfigMismatchError,
    ensure_dataset,
    git_commit,
    last_checkpoint,
    lerobot_train_executable,
    parse_loss,
    resolve_config,
    steps_for,
    train_command,
    train_launcher,
    train_run,
)
from sata.experiments.steps import prepare_folder as _prepare  # noqa: F401

# ------------------------------------------------------------------------------------------------
# the benchmark


def run_benchmark(
    out: str | Path,
    preset: str | Preset = "cpu",
    *,
    executor: str | Executor = "local",
    executor_options: dict | None = None,
    print_fn: Callable[[str], None] = print,
    budget_s: float | None = None,
    **config,
) -> dict:
    """Runs (or resumes) a benchmark into ``out``; ``config``: the fields of ``BenchmarkConfig`` (``tasks``,
    ``steps``, ``eval_workers``, ...). ``executor``: a name of ``executor_names()`` with its
    ``executor_options``, or an ``Executor``. Returns {runs: [{key, dir, status, ...}], failed, tables, ...}."""
    cfg = BenchmarkConfig(out=Path(out), preset=preset, **config)
    if isinstance(executor, str):
        executor = make_executor(executor, **(executor_options or {}))
    return execute(cfg, executor, print_fn=print_fn, budget_s=budget_s)


def execute(cfg: BenchmarkConfig, executor: Executor, print_fn: Callable[[str], None] = print,
            budget_s: float | None = None) -> dict:  # fmt: skip
    """Runs ``cfg``'s plan with ``executor``, then builds the tables from the run folders' JSON."""
    with _terminate_on_sigterm():
        p, out = cfg.preset, cfg.out
        runs = cfg.runs()
        prog = Progress(len(runs), print_fn, budget_s=budget_s)
        est = Estimator()
        if p.size != "cpu":
            est.step_s = float("nan")  # no prior for other sizes; measured after the first run
        est.step_s = p.step_s_prior or est.step_s
        est.demo_s = p.demo_s_prior or est.demo_s
        batch = f"batch {cfg.batch_size}"
        if cfg.train_processes > 1:
            batch += f" ({cfg.train_processes} processes of {cfg.batch_size // cfg.train_processes})"
        from sata.policies.sata.configuration_sata import SIZES, SataConfig  # here: it imports torch and LeRobot

        size = SIZES[p.size]
        schedule = (f" decayed by a cosine to {SataConfig.lr_final:g} after {size['lr_warmup_steps']} warm-up "
                    f"steps (at most a tenth of the run)" if size.get("lr_schedule") == "cosine" else "")  # fmt: skip
        print_fn(f"[benchmark] preset {p.name!r}: {len(runs)} runs, {cfg.demos} demonstrations per task, "
                 f"{cfg.recipe} at {batch}, Adam lr {cfg.lr:g}{schedule}, {cfg.eval_episodes} evaluation episodes"
                 + (f" of the checkpoint chosen by {cfg.select_episodes} validation episodes of each of the last "
                    f"{p.select_last}" if cfg.select_episodes else "") + f", size "
                 f"{p.size!r}, device {cfg.device}; results in {out}"
                 + (f"; executor {executor.describe()}" if executor.name != "local" else ""))  # fmt: skip
        if p.scaled_down:
            print_fn(f"[benchmark] scaled down from the paper's recipe: {p.scaled_down}")
        changed = cfg.changed_from_preset()
        if changed or cfg.env_overrides or cfg.eval_env_overrides or cfg.policy_overrides:
            extra = f", env {cfg.env_overrides}" if cfg.env_overrides else ""
            extra += f", evaluation env {cfg.eval_env_overrides}" if cfg.eval_env_overrides else ""
            extra += f", policy {cfg.policy_overrides}" if cfg.policy_overrides else ""
            print_fn(f"[benchmark] changed from the preset: {changed}{extra}")

        outcome = executor.run(cfg, runs, prog, est)
        if cfg.collect_only:
            return {"out": str(out), "preset": p.name, "datasets": outcome.datasets, "runs": []}
        failed = [r for r in outcome.results if r["status"] == "failed"]
        prog.remaining_s = 0.0
        if failed:
            prog.say(f"{len(runs) - len(failed)} of {len(runs)} runs finished; {len(failed)} failed: "
                     + ", ".join(f"{r['key']} ({r['step']}: {r['error']})" for r in failed))  # fmt: skip
        else:
            prog.say(f"all {len(runs)} runs finished")
        summary = {"out": str(out), "preset": p.name, "runs": outcome.results, "failed": [r["key"] for r in failed],
                   "wall_s": prog.elapsed_s}  # fmt: skip
        if cfg.build_tables:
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


# ------------------------------------------------------------------------------------------------
# sata demo

DEMO_BUDGET_S = 15 * 60


def run_demo(out: str | Path, print_fn: Callable[[str], None] = print, **overrides) -> dict:
    """The ``demo`` preset end to end (collect, train sata, evaluate, video), then the results table; fits 15
    minutes on two CPU cores (docs/experiments.md has the measured times). ``overrides``: BenchmarkConfig
    fields (``demos``, ``steps``, ``eval_episodes``, ...)."""
    from sata.experiments import tables

    t0 = time.perf_counter()
    p = PRESETS["demo"]
    print_fn(f"[demo] SaTA in {DEMO_BUDGET_S // 60} minutes: collect {overrides.get('demos', p.demos)} "
             f"demonstrations of {', '.join(p.tasks)}, train {', '.join(p.methods)} through lerobot-train, "
             f"evaluate in simulation, write a video.")  # fmt: skip
    print_fn(f"[demo] recipe: {p.scaled_down}")
    overrides = {"eval_workers": 2, **overrides}
    summary = run_benchmark(out, "demo", print_fn=print_fn, budget_s=DEMO_BUDGET_S, **overrides)
    runs = tables.load_runs(out)
    md, _, _ = tables.table1(runs)
    print_fn("\n" + md)
    videos = sorted(str(p) for p in Path(out).glob("runs/*/*/seed*/videos/*.mp4"))
    for v in videos:
        print_fn(f"[demo] video: {v}")
    for run in summary["runs"]:  # a failed run has no eval.json
        path = Path(run["dir"]) / "eval.json" if "dir" in run else None
        if path is None or not path.is_file():
            continue
        ev = json.loads(path.read_text())
        lo, hi = ev["success_rate_ci"]
        wins, n = sum(r["is_success"] for r in ev["episode_records"]), len(ev["episode_records"])
        print_fn(f"[demo] {run['key']}: {wins} of {n} evaluation episodes succeeded, SR "
                 f"{100 * ev['success_rate']:.0f} % (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)")  # fmt: skip
    print_fn(f"[demo] done in {_hms(time.perf_counter() - t0)}; tables and plots in {Path(out) / 'tables'}. One "
             "training seed: the interval covers the evaluation episodes' spread, not the seeds'.")  # fmt: skip
    summary["videos"] = videos
    return summary
