"""``sata experts``: the privileged scripted expert and the blind expert of a task over the same seeds.

The blind expert is the same controller with the in-hand pose (or surface pose) replaced by its nominal
value; the gap between the two success rates is what touch can close (issue 4's proof that touch matters).
Episodes are spread over worker processes; each builds its own environment.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from collections.abc import Iterable

from sata.eval.stats import summarize


def _run(args: tuple[str, list[int], str, dict]) -> list[dict]:
    task, seeds, kind, overrides = args
    import sata  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
    from sata.envs import make

    env = make(task, cameras=(), **overrides)  # the experts read privileged state, not images
    out = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        expert = env.make_expert(kind=kind)
        expert.reset()
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(expert.act(obs))
            done = terminated or truncated
        out.append({"seed": seed, **{k: info[k] for k in ("is_success", "first_contact_success", "completion_time_s",
                                                           "end_event", "time_s")}})  # fmt: skip
    env.close()
    return out


def run_expert(task: str, seeds: Iterable[int], blind: bool = False, workers: int = 1, kind: str | None = None,
               **overrides) -> list[dict]:  # fmt: skip
    """Per-episode records (seed, is_success, first_contact_success, completion_time_s, end_event, time_s) of
    the task's ``kind`` of expert (default: ``blind`` if ``blind`` else ``privileged``)."""
    kind = kind or ("blind" if blind else "privileged")
    seeds = list(seeds)
    workers = max(1, min(workers, len(seeds)))
    chunks = [seeds[i::workers] for i in range(workers)]
    jobs = [(task, c, kind, overrides) for c in chunks]
    if workers == 1:
        results = [_run(jobs[0])]
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            results = pool.map(_run, jobs)
    return sorted((e for r in results for e in r), key=lambda e: e["seed"])


def experts_report(task: str, episodes: int, workers: int = 1, seed_start: int = 0,
                   env_overrides: dict | None = None) -> dict:  # fmt: skip
    """Both experts over ``episodes`` collection seeds: rates, intervals and the per-episode records; on the task
    with ``env_overrides`` (config fields) where given."""
    overrides = dict(env_overrides or {})
    from sata.data.seeds import collection_seeds
    from sata.envs import task_class

    seeds = collection_seeds(episodes, start=seed_start)
    expert = run_expert(task, seeds, blind=False, workers=workers, **overrides)
    blind = run_expert(task, seeds, blind=True, workers=workers, **overrides)
    se, sb = summarize(expert), summarize(blind)
    # Experts that act only on what the policy observes (the imitable ones), where the task has them.
    extra = {}
    for kind in task_class(task).expert_kinds:
        if kind not in ("privileged", "blind"):
            eps = run_expert(task, seeds, workers=workers, kind=kind, **overrides)
            extra[kind] = summarize(eps)
            extra[f"{kind}_episodes"] = eps
            extra[f"{kind}_success_rate"] = extra[kind]["success_rate"]
    return {
        "task": task,
        "episodes": episodes,
        "seeds": [seeds[0], seeds[-1]] if seeds else [],
        "env_overrides": overrides,
        "expert_success_rate": se["success_rate"],
        "blind_success_rate": sb["success_rate"],
        "expert_first_contact_success_rate": se["first_contact_success_rate"],
        "blind_first_contact_success_rate": sb["first_contact_success_rate"],
        "expert_completion_time_s": se["completion_time_s"],
        "blind_completion_time_s": sb["completion_time_s"],
        "expert": se,
        "blind": sb,
        "expert_episodes": expert,
        "blind_episodes": blind,
        **extra,
    }


def format_report(r: dict) -> str:
    def row(name, s):
        lo, hi = s["success_rate_ci"]
        t = s["completion_time_s"]
        time_s = "-" if math.isnan(t) else f"{t:.2f} s"
        fc = s["first_contact_success_rate"]
        return f"{name:<8} SR {s['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]  FC {fc:.2f}  time {time_s}"

    rows = [f"{r['task']}: {r['episodes']} episodes", row("expert", r["expert"]), row("blind", r["blind"])]
    rows += [row(k, r[k]) for k in ("observed",) if k in r]
    return "\n".join(rows)
