"""Resumable evaluation: each finished episode's record is appended to a JSON-lines file as it ends, so an
interrupted ``sata eval --json`` (or a ``sata benchmark`` evaluation step) resumes where it stopped.

The file's first line is a header naming what the records belong to: the checkpoint (the SHA-256 of its
weights and of its ``config.json``), the task, the seeds, the environment overrides and the inference
settings. Records are reused only under the same header; a file for anything else is replaced. A rollout is a
pure function of (checkpoint, task, seed, overrides, inference), so a resumed evaluation ends with the records
an uninterrupted one would have (``scripts/reliability.py --faults eval-sigint eval-sigkill`` checks it).
A line cut short by a kill is dropped (its episode runs again) and the file is rewritten without it before any
new line is appended.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sata.utils.io import atomic_write_text, sha256_file

FORMAT = "sata-eval-progress/1"


def progress_path_for(json_path: str | Path) -> Path:
    """Where the episodes of an evaluation that will be written to ``json_path`` are kept meanwhile."""
    p = Path(json_path)
    return p.with_name(p.name + ".episodes.jsonl")


def evaluation_key(checkpoint: Path, task: str, seeds: list[int], seed_range: str, env_overrides: dict | None,
                   inference: dict, blank_tactile: list[str] | None = None,
                   blank_cameras: list[str] | None = None) -> dict[str, Any]:  # fmt: skip
    """The header: what an episode record depends on (JSON-normalised, so it compares with a header read back)."""
    key = {"format": FORMAT, "task": task, "seed_range": seed_range, "seeds": list(seeds),
           "env_overrides": env_overrides or {}, "inference": inference or {}, "blank_tactile": blank_tactile,
           **({"blank_cameras": blank_cameras} if blank_cameras is not None else {}),
           "weights_sha256": sha256_file(checkpoint / "model.safetensors"),
           "config_sha256": sha256_file(checkpoint / "config.json")}  # fmt: skip
    return json.loads(json.dumps(key))


def resume(path: Path, key: dict[str, Any]) -> tuple[dict[int, dict], str | None]:
    """The records already in ``path`` under ``key`` (seed -> record) and a note when the file was set aside.
    Leaves ``path`` holding exactly the header and those records, ready for appending."""
    done: dict[int, dict] = {}
    note = None
    if path.exists():
        lines = path.read_text(errors="replace").splitlines()
        try:
            header = json.loads(lines[0]) if lines else None
        except json.JSONDecodeError:
            header = None
        if header == key:
            for line in lines[1:]:
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue  # cut short by a kill: the episode runs again
                if isinstance(record, dict) and record.get("seed") in key["seeds"]:
                    done[record["seed"]] = record
        else:
            note = (f"{path}: episodes of another evaluation (checkpoint, seeds, overrides or inference differ); "
                    "starting over")  # fmt: skip
    text = "".join(json.dumps(x) + "\n" for x in [key, *done.values()])
    atomic_write_text(path, text)
    return done, note


def append(path: str | Path, record: dict) -> None:
    """Appends one record as one line, in one write, flushed to disk (several worker processes may append)."""
    line = (json.dumps(record) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)
