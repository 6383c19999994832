"""Packs one ``lerobot-train`` run and its ``sata eval`` JSONs into a benchmark folder's layout, so that
``sata tables --out BENCH`` builds Table I, the failure table and the plots from it (and from nothing else).

Runs trained by hand (``lerobot-train --policy.type=sata ...``, evaluated by ``sata eval --json``) then sit
beside ``sata benchmark``'s own::

    BENCH/runs/<task>/<method>/seed<k>/
        config.json          what the run was: recipe, dataset, evaluation (and LeRobot's train_config)
        eval.json            the evaluation the tables read: the one of the run's final step (--eval)
        evals/<name>.json    every other evaluation of the run (other steps, blanked pads, more seeds)
        loss.json            the loss curve, read from the training logs (resumed sessions in order)

The checkpoint a table reports is fixed in advance (the run's last step), or chosen by ``sata select`` on
validation seeds (``--selection``), never by the evaluation it reports.

    python -m sata.experiments.pack --run RUNDIR --logs RUN.log RUN.resume.log --eval E12k.json \
        --starts 0 6000 --extra E6k.json E9k.json --method sata --seed 1 --out docs/results/usb_mate/plug_only
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from sata.experiments.steps import parse_loss
from sata.utils.io import atomic_write_json

FORMAT = "sata-lerobot-run/1"
# what the packed config keeps of the dataset's meta/sata.json (the expert, the task config, the seeds)
COLLECTION_KEYS = ("task", "expert", "seed_start", "target_episodes", "failed", "collection_seeds", "commit")


def changed_fields(task: str, task_config: dict) -> dict:
    """The top-level fields of a recorded task config (``meta/sata.json``'s ``env.task_config``) that differ from
    ``task``'s defaults: the overrides it was collected with. Unknown fields are kept (a newer recorder's)."""
    from sata.envs import task_class

    default = task_class(task).config_class().to_json_dict()
    return {k: v for k, v in task_config.items() if k not in default or default[k] != v}


def read_loss(logs: list[Path], starts: list[int], log_freq: int) -> dict:
    """The loss curve over the training sessions' logs (``starts``: the step each session began at)."""
    text = ""
    for log, start in zip(logs, starts, strict=True):
        text += f"[sata benchmark] session start_step={start} log_freq={log_freq}\n"
        text += log.read_text(errors="replace").replace("\r", "\n") + "\n"
    return parse_loss(text)


def _average_record(model_dir: Path) -> dict | None:
    """``average.json`` of a checkpoint written by ``sata average``, else None."""
    from sata.utils.average import FORMAT as AVERAGE_FORMAT

    path = model_dir / "average.json"
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    return record if record.get("format") == AVERAGE_FORMAT else None


def pack(run: Path, logs: list[Path], starts: list[int], final_eval: Path, extra: list[Path], method: str,
         seed: int, out: Path, preset: str, collect_command: str, train_command: str,
         selection: Path | None = None, source_eval: Path | None = None) -> Path:  # fmt: skip
    """Writes ``out/runs/<task>/<method>/seed<seed>/``; returns that folder. ``selection``: a ``sata select``
    report (``select.json``); the evaluation is then of the checkpoint it chose, and the report and its
    validation rollouts go to ``selection/``. ``source_eval``: a transfer run (``out/transfer/...``):
    ``final_eval`` is the evaluation in the target region and ``source_eval`` that of the same checkpoint in the
    training region (``eval_source.json``); the collection's region is read from the dataset's recorded task
    config (its fields that differ from the task's defaults)."""
    train_cfg_path = run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    if not train_cfg_path.is_file():
        raise FileNotFoundError(f"{run} has no checkpoints/last/pretrained_model/train_config.json: is it a "
                                "lerobot-train output folder?")  # fmt: skip
    train_cfg = json.loads(train_cfg_path.read_text())
    ev = json.loads(final_eval.read_text())
    policy = train_cfg["policy"]
    if policy.get("method") != method or train_cfg["seed"] != seed:
        raise ValueError(f"{train_cfg_path} is method {policy.get('method')!r} seed {train_cfg['seed']}, not "
                         f"{method!r} seed {seed}")  # fmt: skip
    step_dir = Path(ev["policy_path"]).parent.name  # <run>/checkpoints/<step>/pretrained_model
    report = json.loads(selection.read_text()) if selection is not None else None
    average = _average_record(Path(ev["policy_path"]))  # a `sata average` checkpoint: its record
    if average is not None:
        if report is not None:
            raise ValueError(f"{final_eval} evaluates an averaged checkpoint; --selection does not apply")
        steps_avg = [s["step"] for s in average["sources"]]
        if steps_avg[-1] != train_cfg["steps"] or any(
            Path(s["path"]).resolve().parents[2] != run.resolve() for s in average["sources"]
        ):  # fmt: skip
            raise ValueError(f"{final_eval} evaluates an average of steps {steps_avg} of "
                             f"{[s['path'] for s in average['sources']][:1]}...: a packed average ends at this "
                             f"run's ({run}) last step {train_cfg['steps']}")  # fmt: skip
        step_dir = str(steps_avg[-1])
    if report is None and (not step_dir.isdigit() or int(step_dir) != train_cfg["steps"]):
        raise ValueError(f"{final_eval} evaluates checkpoint {step_dir}, not the run's last step "
                         f"{train_cfg['steps']}: without --selection the table's checkpoint is the final one")
    if report is not None:
        if not step_dir.isdigit() or int(step_dir) != report["chosen_step"]:
            raise ValueError(f"{final_eval} evaluates checkpoint {step_dir}, but {selection} chose step "
                             f"{report['chosen_step']}")  # fmt: skip
        if ev.get("seed_range", "evaluation") != "evaluation":
            raise ValueError(f"{final_eval} ran on {ev.get('seed_range')} seeds; a reported result runs on "
                             "evaluation seeds")  # fmt: skip
    if report is not None:
        how = "chosen by validation rollouts (selection/select.json: " + report["rule"] + ")"
    elif average is not None:
        how = f"the average of steps {[s['step'] for s in average['sources']]} (sata average), fixed in advance"
    else:
        how = "the last step, fixed in advance"
    root = Path(train_cfg["dataset"]["root"])
    info = json.loads((root / "meta" / "info.json").read_text())
    collection = json.loads((root / "meta" / "sata.json").read_text())
    task = ev["task"]
    frames, steps, batch = info["total_frames"], train_cfg["steps"], train_cfg["batch_size"]
    config = {
        "format": FORMAT,
        "preset": preset,
        "task": task,
        "method": method,
        "seed": seed,
        "size": policy.get("size"),
        "demos": info["total_episodes"],
        "dataset_frames": frames,
        "steps": steps,
        "epochs": steps * batch / frames,
        "batch_size": batch,
        "lr": train_cfg["optimizer"]["lr"],
        "eval_episodes": ev["episodes"],
        "eval_seeds": ev.get("seeds"),
        "eval_env_overrides": ev.get("env_overrides") or {},
        "eval_inference": ev.get("inference"),
        "collection": {
            **{k: collection[k] for k in COLLECTION_KEYS if k in collection},
            "task_config": collection.get("env", {}).get("task_config"),
            "scene_revision": collection.get("env", {}).get("scene_revision"),
        },
        "collect_command": collect_command,
        "train_command": train_command,
        "checkpoint": how,
        "average": average,
        "checkpoint_step": int(step_dir),
        "train_config": train_cfg,
    }
    src = None
    if source_eval is not None:
        src = json.loads(source_eval.read_text())
        if src.get("policy_path") != ev.get("policy_path") or src.get("seeds") != ev.get("seeds"):
            raise ValueError(f"{source_eval} evaluates {src.get('policy_path')} on seeds {src.get('seeds')}, "
                             f"{final_eval} {ev.get('policy_path')} on {ev.get('seeds')}: a transfer run's two "
                             "evaluations are of one checkpoint on the same seeds")  # fmt: skip
        config["experiment"] = "transfer"
        config["collect_env_overrides"] = changed_fields(task, config["collection"]["task_config"] or {})
        config["eval_source_env_overrides"] = src.get("env_overrides") or {}
    rdir = out / ("runs" if src is None else "transfer") / task / method / f"seed{seed}"
    rdir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(rdir / "config.json", config)
    atomic_write_json(rdir / "eval.json", ev)
    if src is not None:
        atomic_write_json(rdir / "eval_source.json", src)
    loss = read_loss(logs, starts, train_cfg["log_freq"])
    atomic_write_json(rdir / "loss.json", {"key": f"{task}/{method}/seed{seed}", **loss})
    if extra:
        (rdir / "evals").mkdir(exist_ok=True)
        for p in extra:
            shutil.copyfile(p, rdir / "evals" / p.name)
    if report is not None:
        (rdir / "selection").mkdir(exist_ok=True)
        shutil.copyfile(selection, rdir / "selection" / "select.json")
        for row in report["validation"]:
            shutil.copyfile(selection.parent / row["source"], rdir / "selection" / row["source"])
    return rdir


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="lerobot-train's --output_dir")
    ap.add_argument("--logs", type=Path, nargs="+", required=True, help="its logs, in training order")
    ap.add_argument("--starts", type=int, nargs="+", help="the step each log's training session began at "
                    "(default: 0 for one log; required with several)")  # fmt: skip
    ap.add_argument("--eval", type=Path, required=True, help="sata eval --json of the final checkpoint (or, with "
                    "--selection, of the chosen one)")  # fmt: skip
    ap.add_argument("--selection", type=Path, help="sata select's select.json (its validation files beside it)")
    ap.add_argument("--source-eval", type=Path, help="a transfer run: --eval is in the target region, this the "
                    "same checkpoint in the training region (packed under <out>/transfer/)")  # fmt: skip
    ap.add_argument("--extra", type=Path, nargs="*", default=[], help="the run's other evaluation JSONs")
    ap.add_argument("--method", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--out", type=Path, required=True, help="the benchmark-layout folder")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--collect-command", default="")
    ap.add_argument("--train-command", default="")
    a = ap.parse_args()
    given = [*a.logs, a.eval, *a.extra, *(p for p in (a.selection, a.source_eval) if p is not None)]
    missing = [str(p) for p in given if not p.is_file()]
    if missing:
        ap.error(f"no such file: {', '.join(missing)}")
    starts = a.starts or ([0] if len(a.logs) == 1 else None)
    if starts is None:
        ap.error("--starts is needed with several --logs: the step each training session began at")
    if len(starts) != len(a.logs):
        ap.error(f"--starts gives {len(starts)} steps for {len(a.logs)} --logs")
    rdir = pack(a.run, a.logs, starts, a.eval, a.extra, a.method, a.seed, a.out, a.preset, a.collect_command,
                a.train_command, a.selection, a.source_eval)  # fmt: skip
    print(f"wrote {rdir}")


if __name__ == "__main__":
    main()
