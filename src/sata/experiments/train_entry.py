"""``lerobot-train``, unchanged, with one data-loading fix: ``python -m sata.experiments.train_entry ARGS``.

Why. LeRobot 0.6.1 reads the action chunk of a sample (``delta_timestamps``, 20 or 100 future actions) with
``hf_dataset[key][indices]``; with the ``datasets`` version pinned here that decodes every column of those rows,
the seven PNG images included, only to keep ``action``. Measured on usb_insert data (2 cores): 100 ms a sample
with the action chunk against 4.8 ms without it, 147 PNG decodes per sample; a batch of 32 spent 1.7 s in data
loading against 0.3 s in the update. The fix reads the numeric columns straight from the Arrow table (no
decoding) and gives the same tensors (``tests/test_benchmark_e2e.py`` checks it); anything else (image
columns, a dataset with an index mapping) goes through LeRobot's own code. Training is otherwise LeRobot's
``lerobot.scripts.lerobot_train.main``: the same parser, flags, checkpoints and resume.

The frame cache (``sata.data.cache``: every image decoded once, shared by the DataLoader's workers) is
installed by the plugin module ``lerobot_policy_sata``, which LeRobot imports at startup, so plain
``lerobot-train --policy.type=sata`` gets it too; this entry point adds only the class-level action-chunk fix
(which the cached reader also carries, for spawned workers).
"""

from __future__ import annotations

from sata.data.cache import arrow_rows as _arrow_rows  # noqa: F401  (kept for callers of the old name)
from sata.data.cache import query_hf_dataset_fast


def fast_query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
    """Drop-in for ``DatasetReader._query_hf_dataset`` that does not decode images to read actions."""
    return query_hf_dataset_fast(self, query_indices, _ORIGINAL)


_ORIGINAL = None


def install() -> None:
    global _ORIGINAL
    from lerobot.datasets import dataset_reader

    if _ORIGINAL is None:
        _ORIGINAL = dataset_reader.DatasetReader._query_hf_dataset
        dataset_reader.DatasetReader._query_hf_dataset = fast_query_hf_dataset


def _flag_pairs(argv: list[str]) -> list[tuple[str, str]]:
    """(flag, value) of ``--key=value`` and ``--key value`` arguments."""
    pairs, i = [], 0
    while i < len(argv):
        key, sep, value = argv[i].partition("=")
        if not sep and i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            value, i = argv[i + 1], i + 1
        pairs.append((key, value))
        i += 1
    return pairs


def check_policy_choices(argv: list[str]) -> str | None:
    """The error for a ``--policy.<field>=<name>`` of ``--policy.type=sata`` that names no known choice, else None.

    SataConfig's own SataConfigError reaches the user through draccus too, but inside a multi-line "Could not
    decode the value into any of the given types" after LeRobot has started; this says it in one line first."""
    pairs = _flag_pairs(argv)
    if ("--policy.type", "sata") not in pairs:
        return None
    from sata.policies.sata.configuration_sata import SataConfigError, _choose, choices

    known = choices()
    for key, value in pairs:
        name = key.removeprefix("--policy.")
        if key.startswith("--policy.") and name in known:
            try:
                _choose(name, value, known[name])
            except SataConfigError as e:
                return f"--policy.{name}={value}: {e}"
    return None


def check_resume_checkpoint(argv: list[str]) -> str | None:
    """With ``--resume=true``, the error for a ``--config_path`` whose checkpoint is damaged or incomplete (it
    names the files, and the run's intact checkpoints to resume from instead); else None."""
    from pathlib import Path

    from sata.utils.checkpoints import list_checkpoints, verify_checkpoint

    args = dict(_flag_pairs(argv))
    if args.get("--resume", "false").lower() != "true" or not args.get("--config_path"):
        return None
    config_path = Path(args["--config_path"])  # <step>/pretrained_model/train_config.json, or that folder
    checkpoint = (config_path if config_path.is_dir() else config_path.parent).parent
    if not (checkpoint / "training_state").is_dir() and not (checkpoint / "pretrained_model").is_dir():
        return None  # not a checkpoint's config: LeRobot says what it expects
    problems = verify_checkpoint(checkpoint)
    if not problems:
        return None
    intact = [p for p in list_checkpoints(checkpoint.parent) if p.resolve() != checkpoint.resolve()
              and not verify_checkpoint(p)]  # fmt: skip
    instead = (f"; intact checkpoints of this run: {', '.join(p.name for p in intact)} (resume with "
               f"--config_path={intact[0] / 'pretrained_model' / 'train_config.json'})") if intact else (
               "; this run has no intact checkpoint: train again without --resume")  # fmt: skip
    return f"cannot resume from {checkpoint}: {'; '.join(problems)}{instead}"


def main() -> None:
    import sys

    error = check_policy_choices(sys.argv[1:]) or check_resume_checkpoint(sys.argv[1:])
    if error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2)
    install()
    from sata.utils.checkpoints import install_lerobot_hooks

    install_lerobot_hooks()
    from lerobot.scripts.lerobot_train import main as lerobot_train_main

    lerobot_train_main()


if __name__ == "__main__":
    main()
