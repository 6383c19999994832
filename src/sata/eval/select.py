"""``sata select``: choose a run's checkpoint by rollouts on validation seeds, then evaluate it on evaluation seeds.

A run's checkpoint must be chosen by rollouts, never by its loss (success keeps moving after the loss
plateaus, and not always up). Choosing it by the same rollouts that are then reported inflates the result
(the best of several noisy estimates), so the two use disjoint seed ranges (``sata.data.seeds``):

1. every saved checkpoint of the run (``<train_dir>/checkpoints/<step>/``, intact ones only; ``steps``
   restricts them) is rolled out on ``validation_episodes`` validation seeds, each into
   ``<out>/validation_step<N>.json`` (an existing file is kept, an interrupted one resumes from its episodes);
2. the chosen step is the highest validation success rate; ties go to the higher graded progress, then to the
   later step (more training);
3. the chosen checkpoint is rolled out on ``test_episodes`` evaluation seeds into ``<out>/test_step<N>.json``:
   the run's reported result, from initial states that played no part in the choice.

``<out>/select.json`` records every validation row, the rule, the chosen step and the test summary.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from sata.utils.io import atomic_write_json

FORMAT = "sata-select/1"
RULE = "highest validation success rate; ties: higher progress, then the later step"


def run_checkpoints(train_dir: str | Path, steps: Sequence[int] | None = None) -> list[tuple[int, Path]]:
    """(step, pretrained_model folder) of the run's intact checkpoints, by step; ``steps`` keeps only those
    (an asked-for step without an intact checkpoint is an error that lists the ones there are)."""
    from sata.utils.checkpoints import list_checkpoints, verify_checkpoint

    train_dir = Path(train_dir)
    found = {int(p.name): p / "pretrained_model" for p in reversed(list_checkpoints(train_dir / "checkpoints"))
             if not verify_checkpoint(p)}  # fmt: skip
    if not found:
        raise FileNotFoundError(f"{train_dir}: no intact checkpoints under checkpoints/<step>/ (is it a "
                                "lerobot-train output folder?)")  # fmt: skip
    if steps is not None:
        missing = sorted(set(steps) - set(found))
        if missing:
            raise ValueError(f"{train_dir}: no intact checkpoint at step(s) {missing}; there are "
                             f"{sorted(found)}")  # fmt: skip
        found = {s: found[s] for s in steps}
    return sorted(found.items())


def choose(rows: list[dict]) -> dict:
    """The row ``RULE`` picks from ``{"step", "success_rate", "progress"}`` rows."""
    return max(rows, key=lambda r: (r["success_rate"], r.get("progress") or 0.0, r["step"]))


def select_checkpoint(
    train_dir: str | Path,
    task: str,
    out: str | Path,
    *,
    validation_episodes: int = 20,
    test_episodes: int = 40,
    steps: Sequence[int] | None = None,
    inference: dict | None = None,
    env_overrides: dict | None = None,
    workers: int = 1,
    device: str = "cpu",
    print_fn: Callable[[str], None] = print,
    video_dir: str | Path | None = None,
    n_videos: int = 0,
) -> dict:
    """Validation rollouts of every checkpoint, the choice, the test rollouts of the chosen one; returns (and
    writes to ``<out>/select.json``) the report. ``video_dir``/``n_videos``: videos of the chosen checkpoint's
    first test episodes."""
    from sata.eval.progress import progress_path_for
    from sata.eval.rollout import evaluate, format_summary

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpts = run_checkpoints(train_dir, steps)

    def rollout(path: Path, dest: Path, episodes: int, seed_range: str, videos: dict | None = None) -> dict:
        if dest.exists():
            result = json.loads(dest.read_text())
            if result.get("seed_range") != seed_range or result.get("episodes") != episodes:
                have = f"{result.get('episodes')} episodes on {result.get('seed_range')} seeds"
                raise ValueError(f"{dest} holds {have}, not {episodes} {seed_range} ones: delete it, or ask for "
                                 "what it holds")  # fmt: skip
            ran = result.get("inference") or {}
            differs = [k for k, v in (inference or {}).items() if ran.get(k) != v]
            differs += ["env_overrides"] if (result.get("env_overrides") or {}) != (env_overrides or {}) else []
            differs += ["policy_path"] if Path(result.get("policy_path", "")).resolve() != path.resolve() else []
            if differs:
                raise ValueError(f"{dest} was rolled out with other {', '.join(differs)} than asked for now: delete "
                                 "it, or use another --out")  # fmt: skip
            return result
        progress = progress_path_for(dest)  # an interrupted evaluation resumes from its finished episodes
        result = evaluate(path, task, episodes, workers=workers, device=device, inference=inference,
                          env_overrides=env_overrides, seed_range=seed_range, progress_path=progress,
                          **(videos or {}))  # fmt: skip
        atomic_write_json(dest, result)
        progress.unlink(missing_ok=True)
        print_fn(f"[select] step {path.parent.name} ({seed_range}): {format_summary(result)}")
        return result

    rows = []
    for step, path in ckpts:
        dest = out / f"validation_step{step}.json"
        result = rollout(path, dest, validation_episodes, "validation")
        rows.append({"step": step, "success_rate": result["success_rate"], "success_rate_ci": result["success_rate_ci"],
                     "progress": result.get("progress"), "source": dest.name})  # fmt: skip
    best = choose(rows)
    step = best["step"]
    test_name = f"test_step{step}.json"
    videos = {"video_dir": Path(video_dir), "n_videos": n_videos} if video_dir is not None and n_videos else None
    test = rollout(dict(ckpts)[step], out / test_name, test_episodes, "evaluation", videos)
    report = {
        "format": FORMAT,
        "train_dir": str(train_dir),
        "task": task,
        "rule": RULE,
        "validation_episodes": validation_episodes,
        "validation": rows,
        "chosen_step": step,
        "test_episodes": test_episodes,
        "test": {k: test.get(k) for k in ("success_rate", "success_rate_ci", "progress", "end_events", "seeds")},
        "test_source": test_name,
        "inference": inference or {},
        "env_overrides": env_overrides or {},
    }
    atomic_write_json(out / "select.json", report)
    print_fn(format_selection(report))
    return report


def format_selection(report: dict) -> str:
    """Markdown: the validation success per step (the chosen one marked) and the test result."""
    lines = ["| step | validation SR (%) | progress (%) |", "|---:|---:|---:|"]
    for r in report["validation"]:
        mark = " (chosen)" if r["step"] == report["chosen_step"] else ""
        lo, hi = r["success_rate_ci"]
        progress = "-" if r.get("progress") is None else f"{100 * r['progress']:.0f}"
        lines.append(f"| {r['step']:,}{mark} | {100 * r['success_rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}] "
                     f"| {progress} |")  # fmt: skip
    t = report["test"]
    lo, hi = t["success_rate_ci"]
    lines.append(f"\nstep {report['chosen_step']:,} on {report['test_episodes']} evaluation seeds: SR "
                 f"{100 * t['success_rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}] %")  # fmt: skip
    return "\n".join(lines)
