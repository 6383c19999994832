"""``sata ladder``: the learnability ladder of one task, rung by rung, from the same demonstrations.

Why. When every learned policy fails, "the method is worse" and "the pipeline cannot learn this task" look
the same. The ladder separates them:

- **rung 0**: the same ACT trained on the task's privileged low-dimensional state (``privileged_state``: the
  joint state plus ``observation.environment_state``, no image). Its success is the ceiling of the pipeline
  (data, action timing, chunking, normalisation, inference) on the task; far below the expert means a defect
  in the pipeline, not in a representation.
- **rung 1**: every method, evaluated on the same checkpoint under every inference setting (``INFERENCE``:
  the chunk's ``n_action_steps`` run open loop, one action per query, temporal ensembling).
- **rung 2**: success against training steps: the checkpoints saved during training, each evaluated by
  rollouts (``rung2_setting``), so that a checkpoint is chosen by rollouts, never by the loss.

Everything runs through ``sata benchmark`` (``run_benchmark``): the same datasets, the same ``lerobot-train``
runs, the same folders (``<out>/runs/<task>/<method>/seed<k>/``, every checkpoint kept), so a ladder is a
benchmark whose runs are evaluated more than once. The extra evaluations are written next to each run as
``ladder/rung1_<setting>.json`` and ``ladder/rung2_step<N>.json`` (``sata.eval.rollout.evaluate``'s result);
an existing file is not recomputed, so an interrupted ladder resumes. ``<out>/ladder.json`` and
``<out>/ladder.md`` summarise them (success rate with its Wilson interval and graded progress, per run and
as the mean over seeds).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

from sata.utils.io import atomic_write_json, atomic_write_text

INFERENCE: dict[str, dict] = {
    "chunk": {},  # as trained: the preset's n_action_steps of each chunk open loop
    "every_step": {"n_action_steps": 1},  # a new chunk every step, its first action executed
    "ensemble": {"temporal_ensemble_coeff": 0.01},  # ACT's temporal ensembling, m = 0.01
}
"""Inference settings of rung 1, by name (``sata.eval.rollout.inference_settings`` arguments)."""

RUNG0 = "privileged_state"


def _checkpoints(train_dir: Path) -> list[tuple[int, Path]]:
    """(step, pretrained_model dir) of every complete checkpoint of a run, by step."""
    out = []
    for d in (train_dir / "checkpoints").iterdir() if (train_dir / "checkpoints").is_dir() else ():
        if d.name.isdigit() and (d / "pretrained_model" / "config.json").is_file():
            out.append((int(d.name), d / "pretrained_model"))
    return sorted(out)


def _summary(result: dict) -> dict:
    keep = ("success_rate", "success_rate_ci", "first_contact_success_rate", "progress", "progress_ci", "episodes",
            "end_events", "inference", "train_step")  # fmt: skip
    return {k: result[k] for k in keep if k in result}


def run_ladder(
    out: str | Path,
    task: str = "card_slide",
    *,
    methods: Sequence[str] = (RUNG0, "vision_only", "sata"),
    seeds: Sequence[int] = (0,),
    preset: str = "cpu",
    demos: int | None = None,
    steps: int | None = None,
    checkpoints: int = 4,
    eval_episodes: int = 20,
    settings: Sequence[str] = tuple(INFERENCE),
    rung2_setting: str = "ensemble",
    policy_overrides: dict | None = None,
    eval_env_overrides: dict | None = None,
    batch_size: int | None = None,
    shard: str | None = None,
    print_fn: Callable[[str], None] = print,
) -> dict:
    """Trains (or resumes) every (method, seed) of ``task`` with every checkpoint kept, then evaluates rung 1
    (the last checkpoint under every setting) and rung 2 (every checkpoint under ``rung2_setting``)."""
    from sata.eval.progress import progress_path_for
    from sata.eval.rollout import evaluate, format_summary, inference_settings
    from sata.experiments import protocol

    unknown = [s for s in [*settings, rung2_setting] if s not in INFERENCE]
    if unknown:
        raise ValueError(f"unknown inference settings {unknown}; known: {', '.join(INFERENCE)}")
    base = protocol.PRESETS[preset]
    p = dataclasses.replace(base, checkpoints=checkpoints, keep_checkpoints=True, privileged_state=True,
                            expert="auto", inference={}, select_episodes=0)  # fmt: skip (rung 2 is its own)
    out = Path(out)
    summary = protocol.run_benchmark(out, p, tasks=[task], methods=list(methods), seeds=list(seeds), demos=demos,
                                     steps=steps, batch_size=batch_size, eval_episodes=eval_episodes,
                                     policy_overrides=policy_overrides, eval_env_overrides=eval_env_overrides,
                                     shard=shard, build_tables=False, print_fn=print_fn)  # fmt: skip
    rows = []
    for spec in protocol.select(protocol.plan(p, [task], list(methods), list(seeds)), None, shard):
        rdir = protocol.run_dir(out, spec)
        ckpts = _checkpoints(rdir / "train")
        if not ckpts:
            raise RuntimeError(f"{rdir}: no checkpoints (was it trained with keep_checkpoints?)")
        last_step, last = ckpts[-1]
        jobs = [(f"rung1_{name}", last, last_step, name) for name in settings]
        jobs += [(f"rung2_step{step}", path, step, rung2_setting) for step, path in ckpts]
        for stem, path, step, name in jobs:
            dest = rdir / "ladder" / f"{stem}.json"
            if dest.exists():
                result = json.loads(dest.read_text())
            else:
                inference = inference_settings(**INFERENCE[name])
                progress = progress_path_for(dest)  # an interrupted evaluation resumes from its episodes
                result = evaluate(path, task, eval_episodes, inference=inference, env_overrides=eval_env_overrides,
                                  progress_path=progress)  # fmt: skip
                result.update({"key": spec.key, "method": spec.method, "seed": spec.seed, "train_step": step,
                               "setting": name})  # fmt: skip
                atomic_write_json(dest, result)
                progress.unlink(missing_ok=True)
                print_fn(f"[ladder] {spec.key} step {step} {name}: {format_summary(result)}")
            rows.append({"key": spec.key, "method": spec.method, "seed": spec.seed, "rung": int(stem[4]),
                         "setting": name, "step": step, **_summary(result)})  # fmt: skip
    report = {"task": task, "preset": preset, "methods": list(methods), "seeds": list(seeds),
              "eval_episodes": eval_episodes, "settings": {k: INFERENCE[k] for k in settings},
              "rung2_setting": rung2_setting, "rows": rows, "benchmark": summary}  # fmt: skip
    atomic_write_json(out / "ladder.json", report)
    atomic_write_text(out / "ladder.md", format_ladder(rows, task))
    print_fn(format_ladder(rows, task))
    return report


def format_ladder(rows: list[dict], task: str) -> str:
    """Markdown: rung 1 (method x setting) and rung 2 (method x step), success rate % (mean over seeds, with
    the Wilson interval of the pooled episodes) and graded progress %."""
    from sata.eval.stats import wilson_interval

    def cell(rs: list[dict]) -> str:
        if not rs:
            return "-"
        n = sum(r["episodes"] for r in rs)
        k = sum(round(r["success_rate"] * r["episodes"]) for r in rs)
        lo, hi = wilson_interval(k, n)
        prog = sum(r.get("progress", math.nan) for r in rs) / len(rs)
        text = f"{100 * k / n:.0f} [{100 * lo:.0f}, {100 * hi:.0f}] / {100 * prog:.0f}"
        if len({r.get("seed", 0) for r in rs}) > 1:  # pooled seeds: each seed's SR, in seed order
            text += " (seeds " + ", ".join(f"{100 * r['success_rate']:.0f}" for r in
                                           sorted(rs, key=lambda r: r.get("seed", 0))) + ")"  # fmt: skip
        return text

    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = [f"### {task}: rung 1 (last checkpoint; SR % [95% CI] / progress %)", ""]
    settings = list(dict.fromkeys(r["setting"] for r in rows if r["rung"] == 1))
    lines += ["| method | " + " | ".join(settings) + " |", "|---|" + "---:|" * len(settings)]
    for m in methods:
        cells = [cell([r for r in rows if r["rung"] == 1 and r["method"] == m and r["setting"] == s]) for s in settings]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    steps = sorted({r["step"] for r in rows if r["rung"] == 2})
    r2 = next((r["setting"] for r in rows if r["rung"] == 2), "")
    lines += ["", f"### {task}: rung 2 (every checkpoint, {r2}; SR % [95% CI] / progress %)", ""]
    lines += ["| method | " + " | ".join(f"step {s}" for s in steps) + " |", "|---|" + "---:|" * len(steps)]
    for m in methods:
        cells = [cell([r for r in rows if r["rung"] == 2 and r["method"] == m and r["step"] == s]) for s in steps]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def rows_from_folder(folder: str | Path, pool_seeds: bool = False) -> list[dict]:
    """Ladder rows from a folder of ``sata eval`` results named ``<run label>/<setting>_step<N>.json`` (the
    layout of ``docs/results/ladder_<task>/``): one row per file, rung 1 for the last step of a label, rung 2 for
    the ``rung2_setting`` files at every step (``rung2.json`` in the folder names it; default ``ensemble``).
    A label ``<run>@seed<k>`` is training seed k of ``<run>`` (no suffix: seed 0); with ``pool_seeds`` its rows
    are ``<run>``'s, so ``format_ladder`` pools the seeds of a run (rung 1 then takes each seed's last step)."""
    import re

    folder = Path(folder)
    meta = json.loads((folder / "rung2.json").read_text()) if (folder / "rung2.json").exists() else {}
    rung2 = meta.get("setting", "ensemble")
    found = []
    for path in sorted(folder.glob("*/*_step*.json")):
        m = re.fullmatch(r"(.+)_step(\d+)", path.stem)
        if m and m[1] in INFERENCE:
            found.append((path.parent.name, m[1], int(m[2]), json.loads(path.read_text())))
    last = {}
    for label, _, step, _ in found:
        last[label] = max(last.get(label, 0), step)
    rows = []
    for label, setting, step, result in found:
        run, seed = label, 0
        if pool_seeds and (m := re.fullmatch(r"(.+)@seed(\d+)", label)):
            run, seed = m[1], int(m[2])
        base = {"key": label, "method": run, "seed": seed, "setting": setting, "step": step, **_summary(result)}
        if step == last[label]:
            rows.append({**base, "rung": 1})
        if setting == rung2:
            rows.append({**base, "rung": 2})
    return rows


if __name__ == "__main__":  # python -m sata.experiments.ladder FOLDER [TASK] [--pool-seeds]: a folder's tables
    import sys

    argv = [a for a in sys.argv[1:] if a != "--pool-seeds"]
    rows = rows_from_folder(argv[0], pool_seeds="--pool-seeds" in sys.argv)
    print(format_ladder(rows, argv[1] if len(argv) > 1 else "card_slide"))
