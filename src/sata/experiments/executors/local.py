"""The local executor: every step in this process, one after another (collect every dataset, then train and
evaluate each run in plan order); a failing step stops the benchmark. ``sata benchmark``'s default."""

from __future__ import annotations

from sata.experiments.executors import Executor, Outcome, estimate_remaining
from sata.experiments.plan import BenchmarkConfig, RunSpec, dataset_jobs, dataset_key, run_envs
from sata.experiments.progress import Estimator, Progress, StepClock, _hms
from sata.experiments.steps import collect_dataset, evaluate_step, prepare_run, train_step


class LocalExecutor(Executor):
    name = "local"

    def run(self, cfg: BenchmarkConfig, runs: list[RunSpec], prog: Progress, est: Estimator) -> Outcome:
        datasets: dict[tuple, dict] = {}
        jobs = dataset_jobs(cfg, runs)

        def remaining(from_index: int, datasets_left: int) -> float:
            frames = [d["frames"] for d in datasets.values()]
            return estimate_remaining(cfg, est, frames, len(runs) - from_index, datasets_left)

        # Datasets first: every run of a task shares them.
        for i, job in enumerate(jobs):
            prog.remaining_s = remaining(0, len(jobs) - i)
            data = collect_dataset(cfg, job, prog.say)
            if data["new_demos"]:
                est.note("demo", data["wall_s"] / data["new_demos"])
            datasets[job.key] = data
        if cfg.collect_only:
            return Outcome(list(datasets.values()))

        results = []
        for index, spec in enumerate(runs):
            prog.k = index + 1
            data = datasets[dataset_key(spec.task, run_envs(cfg, spec).source)]
            prog.remaining_s = remaining(index, 0)
            job = prepare_run(cfg, spec, index + 1, data)
            if job.done:
                prog.say("finished earlier (eval.json present, same configuration): skipped", spec.key)
                results.append({"key": spec.key, "dir": str(job.rdir), "status": "skipped"})
                continue
            config = job.config
            clock = StepClock(config["batch_size"])

            def on_step(done: int, _index=index, _clock=clock, _config=config, _key=spec.key) -> None:
                # The step time of this run so far replaces the estimate (the machine's load changes).
                if (step_s := _clock.tick(done)) is not None:
                    est.step_s = step_s
                rest = remaining(_index, 0) - est.train_startup_s - done * est.step_s * _clock.scale
                prog.remaining_s = max(rest, 0.0)
                prog.say(f"training {done}/{_config['steps']} steps", _key, force=False)

            prog.say(f"training {config['method']} on {config['task']}: {config['steps']} steps at batch "
                     f"{config['batch_size']} ({config['epochs']:g} epochs of {data['frames']} frames)",
                     spec.key)  # fmt: skip
            info = train_step(job, on_step)
            if info["trained_steps"]:
                est.note("step", max(0.01, info["wall_s"] - est.train_startup_s) / info["trained_steps"]
                         / clock.scale)  # fmt: skip
            prog.remaining_s = remaining(index, 0) - est.run_s(config["steps"], cfg.batch_size, 0) + est.eval_startup_s
            prog.say(f"trained ({_hms(info['wall_s'])}); evaluating {cfg.eval_episodes} episodes"
                     + (f" (checkpoint chosen by {cfg.select_episodes} validation episodes each)" if cfg.select_episodes
                        else ""), spec.key)
            for done in evaluate_step(job, info["model"], info["train_step"], cfg.eval_workers,
                                      say=lambda text, _key=spec.key: prog.say(text, _key)):  # fmt: skip
                episodes = cfg.rollouts_per_run if done["name"] == "eval.json" else cfg.eval_episodes
                est.note("eval", done["wall_s"] / max(1, episodes))
            results.append({"key": spec.key, "dir": str(job.rdir), "status": "ran", "train_wall_s": info["wall_s"]})
        return Outcome(list(datasets.values()), results)


EXECUTOR = LocalExecutor
