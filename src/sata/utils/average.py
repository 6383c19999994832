"""``sata average``: one checkpoint whose weights are the uniform average of several checkpoints of a run.

Stochastic weight averaging (Izmailov et al., 2018): with a constant learning rate, successive checkpoints lie
around a wide region of low loss, and their average sits nearer its centre than any one of them. Here it is a
rule fixed before any rollout (say, the last four checkpoints of a run), so its result needs no choice among
checkpoints: an alternative to choosing by validation rollouts when success swings between checkpoints
(docs/results.md, sessions 18-19). The models here normalise with GroupNorm or frozen BatchNorm, so averaged
weights need no recomputed batch statistics.

Floating-point tensors are averaged in float64 and stored in their own dtype; any other tensor (integer buffers:
counters, index tables) must be equal in every checkpoint, else it is an error naming the key. Everything except
``model.safetensors`` (config, processors, train_config) is copied from the last checkpoint given, and
``average.json`` records the sources (with each file's SHA-256) and the rule. The folder is written beside and
renamed into place, so it is always complete.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

from sata.utils.io import atomic_write_json, sha256_file

FORMAT = "sata-average/1"
WEIGHTS = "model.safetensors"


def average_checkpoints(checkpoints: Sequence[str | Path], out: str | Path) -> Path:
    """Writes ``<out>/pretrained_model/`` with the average of ``checkpoints`` (``pretrained_model`` folders, or
    step folders holding one); returns it."""
    import torch
    from safetensors.torch import load_file, save_file

    from sata.eval.rollout import resolve_checkpoint

    if len(checkpoints) < 2:
        raise ValueError(f"averaging needs at least two checkpoints, got {len(checkpoints)}")
    paths = [resolve_checkpoint(p) for p in checkpoints]
    for p in paths:
        if not (p / WEIGHTS).is_file():
            raise FileNotFoundError(f"{p} has no {WEIGHTS}")
    first = load_file(paths[0] / WEIGHTS)
    sums = {k: v.double() if v.is_floating_point() else v.clone() for k, v in first.items()}
    for p in paths[1:]:
        sd = load_file(p / WEIGHTS)
        if set(sd) != set(first):
            extra, missing = sorted(set(sd) - set(first)), sorted(set(first) - set(sd))
            raise ValueError(f"{p / WEIGHTS} holds other tensors than {paths[0] / WEIGHTS}: extra {extra[:5]}, "
                             f"missing {missing[:5]} (checkpoints of one run have the same keys)")  # fmt: skip
        for k, v in sd.items():
            if v.shape != first[k].shape or v.dtype != first[k].dtype:
                raise ValueError(f"{p / WEIGHTS}: {k} is {tuple(v.shape)} {v.dtype}, {paths[0] / WEIGHTS} has "
                                 f"{tuple(first[k].shape)} {first[k].dtype}")  # fmt: skip
            if v.is_floating_point():
                sums[k] += v.double()
            elif not torch.equal(v, sums[k]):
                raise ValueError(f"{p / WEIGHTS}: the non-float tensor {k} differs from {paths[0] / WEIGHTS}'s; "
                                 "only floating-point tensors can be averaged")  # fmt: skip
    n = len(paths)
    averaged = {k: (v / n).to(first[k].dtype) if first[k].is_floating_point() else v for k, v in sums.items()}

    out = Path(out)
    dest = out / "pretrained_model"
    tmp = out / "pretrained_model.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    last = paths[-1]
    for f in last.iterdir():  # config, processors, train_config: the last checkpoint's
        if f.is_file() and f.name != WEIGHTS:
            shutil.copy2(f, tmp / f.name)
    save_file({k: v.contiguous() for k, v in averaged.items()}, str(tmp / WEIGHTS))
    atomic_write_json(tmp / "average.json", {
        "format": FORMAT,
        "rule": f"uniform average of {n} checkpoints (floating-point tensors; the rest equal in all)",
        "sources": [{"path": str(p), "step": _step_of(p), "sha256": sha256_file(p / WEIGHTS)} for p in paths],
        "files_from": str(last),
    })  # fmt: skip
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return dest


def _step_of(path: Path) -> int | None:
    """The training step of ``<run>/checkpoints/<step>/pretrained_model``, else None."""
    name = path.parent.name
    return int(name) if name.isdigit() else None
