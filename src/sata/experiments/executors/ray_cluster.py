"""The Ray executor (``sata benchmark --executor ray``): every step of the plan is a Ray task with its resources
declared (``BenchmarkConfig.resources``: CPUs and GPUs of collection, training and evaluation), and Ray's
object references carry the dependencies: a task's dataset is collected once, each run's training starts when
that dataset's reference resolves, and its evaluation when its training's does. Ray places the tasks on the
cluster's nodes as resources free up.

- Where: ``address`` connects to a running cluster (``ray.init(address=...)``: ``auto``, or the head's
  ``HOST:PORT``, from a node of it; Ray Client's ``ray://`` addresses would need ``ray[client]``); without it a
  Ray instance starts on this machine with ``num_cpus`` CPUs (default: all) and stops at the end.
- Files: the steps read and write ``cfg.out`` (datasets, run folders), so on a cluster it must be a path every
  node sees the same (NFS, a parallel filesystem), and every node needs this package installed as here.
- Progress: the tasks send their lines (collection, training start, training steps) through a
  ``ray.util.queue.Queue``; the driver prints them with the elapsed time and an ETA that counts the runs that
  fit side by side.
- Failures: a failing step fails its run (and, for a dataset, that task's runs) and is reported; the others go
  on. Resume is the steps' own: a rerun skips finished runs and resumes trainings from their checkpoints,
  exactly as under the local executor (the same functions run).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import socket
import threading
from pathlib import Path

from sata.experiments.executors import Executor, Outcome, estimate_remaining
from sata.experiments.plan import BenchmarkConfig, DatasetJob, RunSpec, dataset_jobs, dataset_key, run_dir, run_envs
from sata.experiments.progress import Estimator, Progress, StepClock, _hms
from sata.experiments.steps import RunJob, collect_dataset, evaluate_step, prepare_run, train_step

LOCAL_OBJECT_STORE_BYTES = 256 * 1024**2
"""The object store of a Ray instance started here: the tasks pass only small dictionaries (the data lives in
files), so Ray's default (30 % of memory) would only take memory from training."""


# ------------------------------------------------------------------------------------------------
# the tasks (run in Ray's worker processes)

DRIVER_POLL_S = 0.25
"""How often a task on the driver's machine checks that the driver is alive."""


def _start_ticks(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot, /proc/<pid>/stat field 22), None if there is
    none or it has exited (a zombie not yet reaped): with the pid it names one process, which a reused pid does
    not match."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()  # the fields after "(comm)": field 3 (state) is fields[0]
    return None if fields[0] in ("Z", "X") else int(fields[19])  # field 22: starttime


def _this_machine() -> tuple[str, str]:
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = ""
    return socket.gethostname(), boot


def _driver_identity() -> dict | None:
    """Who the driver is, for ``_watch_driver`` (None where /proc is not there)."""
    ticks = _start_ticks(os.getpid())
    return None if ticks is None else {"machine": _this_machine(), "pid": os.getpid(), "ticks": ticks}


_WATCHED: set[tuple[int, int]] = set()


def _watch_driver(driver: dict | None) -> None:
    """On the driver's machine, ends this worker as soon as the driver is gone (its trainings die with the worker:
    PR_SET_PDEATHSIG). Ray kills a dead driver's workers too, but only once it notices, which on a loaded
    machine took seconds: long enough for a killed benchmark's training to run on and finish. Armed only where
    the worker sees the driver's own process (same machine and pid namespace); elsewhere Ray's own cleanup
    stands."""
    if not driver or driver["machine"] != _this_machine() or _start_ticks(driver["pid"]) != driver["ticks"]:
        return
    if (driver["pid"], driver["ticks"]) in _WATCHED:  # Ray reuses a worker for the driver's next task
        return
    _WATCHED.add((driver["pid"], driver["ticks"]))

    def watch() -> None:
        while _start_ticks(driver["pid"]) == driver["ticks"]:
            threading.Event().wait(DRIVER_POLL_S)
        os._exit(1)  # no cleanup to run: the driver that would read the results is gone

    threading.Thread(target=watch, name="sata-driver-watch", daemon=True).start()


def _sender(queue, k: int | None, key: str | None):
    def say(text: str) -> None:
        queue.put_nowait(("say", k, key, text))

    return say


def _collect_task(cfg: BenchmarkConfig, job: DatasetJob, queue, driver: dict | None = None) -> dict:
    _watch_driver(driver)
    return collect_dataset(cfg, job, _sender(queue, None, None))


def _train_task(cfg: BenchmarkConfig, spec: RunSpec, k: int, data: dict, queue, driver: dict | None = None) -> dict:
    _watch_driver(driver)
    job = prepare_run(cfg, spec, k, data)
    if job.done:
        return {"job": job, "info": None}
    config, say = job.config, _sender(queue, k, spec.key)
    clock, last = StepClock(config["batch_size"]), [-math.inf]

    def on_step(done: int) -> None:
        import time

        step_s = clock.tick(done)
        now = time.perf_counter()
        if now - last[0] >= 5.0 or done == config["steps"]:  # the driver prints one in 15 s anyway
            last[0] = now
            queue.put_nowait(("step", k, spec.key, done, config["steps"], step_s))

    say(f"training {config['method']} on {config['task']}: {config['steps']} steps at batch {config['batch_size']} "
        f"({config['epochs']:g} epochs of {data['frames']} frames)")  # fmt: skip
    return {"job": job, "info": train_step(job, on_step)}


def _evaluate_task(cfg: BenchmarkConfig, trained: dict, queue, driver: dict | None = None) -> dict:
    _watch_driver(driver)
    job, info = trained["job"], trained["info"]
    if info is None:
        return {"job": job, "evals": None}
    evals = evaluate_step(job, info["model"], info["train_step"], cfg.eval_workers, say=lambda text: None)
    return {"job": job, "evals": evals, "train_wall_s": info["wall_s"]}


# ------------------------------------------------------------------------------------------------
# the driver


def _reason(error: BaseException) -> str:
    """The original exception of a Ray error, in one line."""
    cause = getattr(error, "cause", None) or error
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}"


class RayExecutor(Executor):
    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        if address and num_cpus:
            raise ValueError("num_cpus sizes a Ray instance started here; with an address the cluster's own "
                             "resources count")  # fmt: skip
        self.address, self.num_cpus = address, num_cpus

    def describe(self) -> str:
        return f"ray ({self.address or 'a local instance'})"

    def run(self, cfg: BenchmarkConfig, runs: list[RunSpec], prog: Progress, est: Estimator) -> Outcome:
        import ray

        started = not ray.is_initialized()
        if started:
            opts = {"include_dashboard": False, "logging_level": logging.WARNING}
            if self.address:
                opts["address"] = self.address
            else:
                opts.update(num_cpus=self.num_cpus, object_store_memory=LOCAL_OBJECT_STORE_BYTES)
            ray.init(**opts)
        try:
            return self._run(ray, cfg, runs, prog, est)
        finally:
            if started:
                ray.shutdown()

    def _run(self, ray, cfg: BenchmarkConfig, runs: list[RunSpec], prog: Progress, est: Estimator) -> Outcome:
        from ray.util.queue import Queue

        res = cfg.resources
        total = ray.cluster_resources()
        cpus, gpus = total.get("CPU", 0), total.get("GPU", 0)
        for step, need in res.items():
            if need["num_cpus"] > cpus or need["num_gpus"] > gpus:
                raise ValueError(f"the {step} step asks for {need} but the Ray cluster has {cpus:g} CPUs and "
                                 f"{gpus:g} GPUs: it would never start (set --resources {step}.num_cpus=... or "
                                 "use a larger cluster)")  # fmt: skip
        fits = [cpus / res["train"]["num_cpus"] if res["train"]["num_cpus"] else math.inf]
        fits += [gpus / res["train"]["num_gpus"]] if res["train"]["num_gpus"] else []
        parallel = max(1.0, min(math.floor(min(fits)), len(runs) or 1))
        prog.say(f"ray: {cpus:g} CPUs, {gpus:g} GPUs; per step {res}; up to {parallel:g} trainings at a time")

        queue = Queue(actor_options={"num_cpus": 0})
        collect = ray.remote(_collect_task)
        train = ray.remote(_train_task)
        evaluate = ray.remote(_evaluate_task)
        jobs = dataset_jobs(cfg, runs)
        driver = _driver_identity()
        pending: dict = {}  # ObjectRef -> (what, subject, k)
        data_refs = {}
        for job in jobs:
            ref = collect.options(**res["collect"], name=f"collect {job.task}").remote(cfg, job, queue, driver)
            data_refs[job.key] = ref
            pending[ref] = ("collect", job, None)
        if not cfg.collect_only:
            for k, spec in enumerate(runs, 1):
                data_ref = data_refs[dataset_key(spec.task, run_envs(cfg, spec).source)]
                t = train.options(**res["train"], name=f"train {spec.key}").remote(
                    cfg, spec, k, data_ref, queue, driver
                )
                e = evaluate.options(**res["evaluate"], name=f"evaluate {spec.key}").remote(cfg, t, queue, driver)
                pending[t], pending[e] = ("train", spec, k), ("evaluate", spec, k)

        datasets: dict[tuple, dict] = {}
        results: dict[str, dict] = {}
        datasets_left, runs_left = len(jobs), len(runs) if not cfg.collect_only else 0

        def remaining() -> float:
            frames = [d["frames"] for d in datasets.values()]
            return estimate_remaining(cfg, est, frames, runs_left, datasets_left, parallel)

        def drain() -> None:
            n = queue.qsize()
            for item in queue.get_nowait_batch(n) if n else ():
                if item[0] == "say":
                    _, k, key, text = item
                    prog.say(text, key, k=k)
                else:
                    _, k, key, done, steps, step_s = item
                    if step_s is not None:
                        est.step_s = step_s
                    prog.say(f"training {done}/{steps} steps", key, force=False, k=k)

        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                drain()
                prog.remaining_s = remaining()
                for ref in ready:
                    what, subject, k = pending.pop(ref)
                    try:
                        value = ray.get(ref)
                    except ray.exceptions.RayError as e:
                        if what == "collect":
                            datasets_left -= 1
                            prog.say(f"collecting {subject.task} failed: {_reason(e)}; its runs fail with it")
                        elif subject.key not in results:
                            runs_left -= 1
                            results[subject.key] = {"key": subject.key, "dir": str(run_dir(cfg.out, subject)),
                                                    "status": "failed", "step": what, "error": _reason(e)}
                            prog.say(f"FAILED in {what}: {_reason(e)}", subject.key, k=k)
                        continue
                    if what == "collect":
                        datasets_left -= 1
                        datasets[subject.key] = value
                        if value["new_demos"]:  # (the task itself said "demonstrations ready")
                            est.note("demo", value["wall_s"] / value["new_demos"])
                    elif what == "train":
                        self._trained(value, prog, est, cfg)
                    elif subject.key not in results:
                        runs_left -= 1
                        results[subject.key] = self._evaluated(value, prog, est, cfg)
                prog.remaining_s = remaining()
            drain()
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):  # already finished or gone
                    ray.cancel(ref, force=True)  # kills the worker; its lerobot-train dies with it
            raise
        finally:
            with contextlib.suppress(Exception):
                queue.shutdown()
        ordered = [results[s.key] for s in runs if s.key in results] if not cfg.collect_only else []
        return Outcome([datasets[j.key] for j in jobs if j.key in datasets], ordered)

    @staticmethod
    def _trained(value: dict, prog: Progress, est: Estimator, cfg: BenchmarkConfig) -> None:
        job: RunJob = value["job"]
        info = value["info"]
        if info is None:
            prog.say("finished earlier (eval.json present, same configuration): skipped", job.spec.key, k=job.index)
            return
        if info["trained_steps"]:
            scale = max(job.config["batch_size"], 8) / 64
            est.note("step", max(0.01, info["wall_s"] - est.train_startup_s) / info["trained_steps"] / scale)
        prog.say(f"trained ({_hms(info['wall_s'])}); evaluating {cfg.eval_episodes} episodes", job.spec.key,
                 k=job.index)  # fmt: skip

    @staticmethod
    def _evaluated(value: dict, prog: Progress, est: Estimator, cfg: BenchmarkConfig) -> dict:
        job: RunJob = value["job"]
        key, rdir = job.spec.key, str(Path(job.rdir))
        if value["evals"] is None:
            return {"key": key, "dir": rdir, "status": "skipped"}
        for done in value["evals"]:
            episodes = cfg.rollouts_per_run if done["name"] == "eval.json" else cfg.eval_episodes
            est.note("eval", done["wall_s"] / max(1, episodes))
            prog.say(f"{done['name']}: {done['summary']}", key, k=job.index)
        train_wall = value.get("train_wall_s")
        return {"key": key, "dir": rdir, "status": "ran", "train_wall_s": train_wall}


EXECUTOR = RayExecutor
