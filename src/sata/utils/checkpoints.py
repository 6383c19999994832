"""Training checkpoints that are written atomically and checked before a run resumes from them.

LeRobot 0.6.1's ``lerobot-train`` writes a checkpoint's files straight into ``checkpoints/<step>/`` and then
re-points ``checkpoints/last`` by unlinking it and creating it again. A run killed inside either leaves a
half-written checkpoint, or no ``last`` at all, and a later ``--resume=true`` fails in a traceback (or, for
bytes damaged from outside, loads them). ``install_lerobot_hooks`` wraps both functions in
``lerobot.scripts.lerobot_train``:

- the checkpoint is written into ``<step>.partial/``, then a manifest (``sata_manifest.json``: the size and
  SHA-256 of every file) is added, and only then is the folder renamed to ``<step>/``: a ``<step>/`` folder
  is always complete;
- ``last`` is replaced in one ``rename`` of a new symlink over it: it always exists once the first checkpoint
  does, and names a complete one.

``verify_checkpoint`` checks a checkpoint against its manifest (or, for one written by stock LeRobot, checks
that its JSON parses and its safetensors files are whole), and ``resume_point`` picks the newest intact one of
a run, so ``sata benchmark`` resumes from the checkpoint before a damaged one instead of failing, and
``python -m sata.experiments.train_entry --resume=true`` refuses a damaged one in one line that lists the
intact ones. The weights themselves are LeRobot's files, unchanged.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path

from sata.utils.io import atomic_write_json, sha256_file

MANIFEST = "sata_manifest.json"
PARTIAL_SUFFIX = ".partial"
DAMAGED_SUFFIX = ".damaged"

_ORIGINAL_SAVE = None
_ORIGINAL_UPDATE_LAST = None


def write_manifest(checkpoint_dir: str | Path) -> Path:
    """Writes ``sata_manifest.json`` into ``checkpoint_dir``: {relative path: {"bytes", "sha256"}} of every file."""
    root = Path(checkpoint_dir)
    files = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != MANIFEST:
            files[p.relative_to(root).as_posix()] = {"bytes": p.stat().st_size, "sha256": sha256_file(p)}
    return atomic_write_json(root / MANIFEST, {"format": 1, "files": files})


def _safetensors_problem(path: Path) -> str | None:
    """Why ``path`` is not a whole safetensors file, or None. Reads only its header."""
    size = path.stat().st_size
    try:
        with open(path, "rb") as f:
            (n,) = struct.unpack("<Q", f.read(8))
            if n > size - 8:
                return f"{path}: header of {n} bytes in a file of {size}"
            header = json.loads(f.read(n))
        end = max((v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"), default=0)
    except (OSError, struct.error, ValueError, KeyError, TypeError, IndexError) as e:
        return f"{path}: not a safetensors file ({type(e).__name__}: {e})"
    if 8 + n + end != size:
        return f"{path}: {size} bytes, its header describes {8 + n + end}"
    return None


def verify_checkpoint(checkpoint_dir: str | Path) -> list[str]:
    """What is wrong with a LeRobot checkpoint folder (``checkpoints/<step>``), each naming its file; [] if
    nothing. With a manifest, every file it lists must be there with its size and SHA-256 (this catches
    damage of any kind); without one (stock LeRobot), the JSON files must parse and the safetensors files must
    be whole."""
    root = Path(checkpoint_dir)
    if not root.is_dir():
        return [f"{root}: no such checkpoint folder"]
    problems = []
    for rel in ("pretrained_model/config.json", "pretrained_model/train_config.json",
                "training_state/training_step.json"):  # fmt: skip
        p = root / rel
        try:
            json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as e:
            problems.append(f"{p}: unreadable ({type(e).__name__})")
    manifest = root / MANIFEST
    if manifest.is_file():
        try:
            files = json.loads(manifest.read_text())["files"]
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as e:
            return [*problems, f"{manifest}: unreadable ({type(e).__name__})"]
        for rel, want in files.items():
            p = root / rel
            if not p.is_file():
                problems.append(f"{p}: missing")
            elif p.stat().st_size != want["bytes"]:
                problems.append(f"{p}: {p.stat().st_size} bytes, {want['bytes']} when it was written")
            elif sha256_file(p) != want["sha256"]:
                problems.append(f"{p}: its bytes changed since it was written (SHA-256)")
        return sorted(set(problems))
    weights = root / "pretrained_model" / "model.safetensors"
    if not weights.is_file():
        problems.append(f"{weights}: missing")
    for p in sorted(root.rglob("*.safetensors")):
        if problem := _safetensors_problem(p):
            problems.append(problem)
    return problems


def checkpoint_step(checkpoint_dir: str | Path) -> int | None:
    """The step recorded in ``training_state/training_step.json``, or None."""
    try:
        return int(json.loads((Path(checkpoint_dir) / "training_state" / "training_step.json").read_text())["step"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None


def list_checkpoints(checkpoints_dir: str | Path) -> list[Path]:
    """The step folders of ``checkpoints/`` (names of digits only), newest first."""
    d = Path(checkpoints_dir)
    if not d.is_dir():
        return []
    found = [p for p in d.iterdir() if p.is_dir() and not p.is_symlink() and p.name.isdigit()]
    return sorted(found, key=lambda p: int(p.name), reverse=True)


def resume_point(checkpoints_dir: str | Path) -> tuple[Path | None, dict[Path, list[str]]]:
    """The newest intact checkpoint folder of a run, and the damaged ones newer than it with their problems.
    (None, {...}) when none is intact. ``last``'s target counts even where its name is not a step number."""
    d = Path(checkpoints_dir)
    candidates = list_checkpoints(d)
    last = d / "last"
    if (last.is_symlink() or last.is_dir()) and last.resolve() not in {p.resolve() for p in candidates}:
        candidates.insert(0, last.resolve())
    damaged = {}
    for p in candidates:
        problems = verify_checkpoint(p)
        if not problems and checkpoint_step(p) is not None:
            return p, damaged
        damaged[p] = problems or [f"{p}: no training step recorded"]
    return None, damaged


def point_last_at(checkpoint_dir: str | Path) -> None:
    """Makes ``checkpoints/last`` a symlink to ``checkpoint_dir`` in one rename (never absent in between)."""
    checkpoint_dir = Path(checkpoint_dir)
    last = checkpoint_dir.parent / "last"
    tmp = checkpoint_dir.parent / ".last.tmp"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    tmp.symlink_to(checkpoint_dir.name)
    os.replace(tmp, last)


def set_aside(checkpoint_dir: str | Path) -> Path:
    """Renames a damaged checkpoint to ``<step>.damaged`` (kept for inspection, never resumed from)."""
    checkpoint_dir = Path(checkpoint_dir)
    dest = checkpoint_dir.with_name(checkpoint_dir.name + DAMAGED_SUFFIX)
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(checkpoint_dir, dest)
    return dest


def save_checkpoint_atomic(*args, **kwargs) -> None:
    """LeRobot's ``save_checkpoint`` into ``<step>.partial/``, then the manifest, then one rename to ``<step>/``."""
    if "checkpoint_dir" in kwargs:
        final = Path(kwargs.pop("checkpoint_dir"))
    else:
        final, args = Path(args[0]), args[1:]
    staging = final.with_name(final.name + PARTIAL_SUFFIX)
    if staging.exists():
        shutil.rmtree(staging)  # left by a run killed while writing it
    _ORIGINAL_SAVE(staging, *args, **kwargs)
    write_manifest(staging)
    if final.exists():  # a resumed run writing a step again (after a rollback): replace it whole
        old = final.with_name(final.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(final, old)
        os.replace(staging, final)
        shutil.rmtree(old)
    else:
        os.replace(staging, final)


def update_last_checkpoint_atomic(checkpoint_dir: Path) -> Path:
    point_last_at(checkpoint_dir)
    return Path(checkpoint_dir).parent / "last"


def install_lerobot_hooks() -> None:
    """Wraps ``save_checkpoint`` and ``update_last_checkpoint`` where ``lerobot-train``'s loop calls them
    (the names it imported into ``lerobot.scripts.lerobot_train``). Idempotent."""
    global _ORIGINAL_SAVE, _ORIGINAL_UPDATE_LAST
    from lerobot.scripts import lerobot_train

    if _ORIGINAL_SAVE is None:
        _ORIGINAL_SAVE = lerobot_train.save_checkpoint
        _ORIGINAL_UPDATE_LAST = lerobot_train.update_last_checkpoint
    lerobot_train.save_checkpoint = save_checkpoint_atomic
    lerobot_train.update_last_checkpoint = update_last_checkpoint_atomic
