"""Refuse a checkpoint whose processor files would make LeRobot import and run an arbitrary class.

Why. A LeRobot checkpoint's ``policy_preprocessor.json`` / ``policy_postprocessor.json`` list the processor steps
of the pipeline. A step given by ``"registry_name"`` resolves through LeRobot's ``ProcessorStepRegistry`` (the
classes LeRobot and the installed plugins registered). A step given by ``"class"`` is imported by its dotted
path and instantiated with the JSON's ``"config"`` as keyword arguments before anything checks that it is a
processor step: ``{"class": "subprocess.Popen", "config": {"args": ["sh", "-c", "..."]}}`` runs a command
when the checkpoint loads. ``check_processor_files`` reads those files as plain JSON (nothing is imported) and
raises ``UnsafeCheckpointError`` naming the file and the step unless every step is a registered processor step
(by registry name, or by the exact ``module.Class`` path of a registered class). Every path where SaTA loads a
checkpoint (``sata.eval.rollout.load_policy``: ``sata eval``, the benchmark's evaluations, the demo) calls it
first.
"""

from __future__ import annotations

import json
from pathlib import Path

PROCESSOR_FILES = ("policy_preprocessor.json", "policy_postprocessor.json")


class UnsafeCheckpointError(ValueError):
    """A checkpoint file names something that is not a registered processor step."""


def registered_steps() -> dict[str, str]:
    """``module.Class`` path -> registry name of every processor step LeRobot (and its plugins) registered."""
    from lerobot.processor.pipeline import ProcessorStepRegistry

    import lerobot_policy_sata  # noqa: F401  (registers SaTA's own steps, if any)

    names = ProcessorStepRegistry.list()
    return {f"{ProcessorStepRegistry.get(n).__module__}.{ProcessorStepRegistry.get(n).__qualname__}": n for n in names}


def check_processor_files(checkpoint: str | Path) -> None:
    """Raises ``UnsafeCheckpointError`` unless every step of the checkpoint's processor files is a registered
    processor step; a file that is not valid JSON or not a pipeline is refused too, naming the file."""
    root = Path(checkpoint)
    known = registered_steps()
    registry_names = set(known.values())
    for name in PROCESSOR_FILES:
        path = root / name
        if not path.is_file():
            continue
        try:
            spec = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise UnsafeCheckpointError(f"{path}: not a readable JSON processor file ({e})") from e
        steps = spec.get("steps") if isinstance(spec, dict) else None
        if not isinstance(steps, list):
            raise UnsafeCheckpointError(
                f"{path}: expected a JSON object with a list 'steps', got {type(spec).__name__}"
            )
        for i, step in enumerate(steps):
            if not isinstance(step, dict):
                raise UnsafeCheckpointError(f"{path}: step {i} is a {type(step).__name__}, expected an object")
            if "registry_name" in step:
                if step["registry_name"] not in registry_names:
                    raise UnsafeCheckpointError(
                        f"{path}: step {i} names registry entry {step['registry_name']!r}, which is not a "
                        f"registered processor step; registered: {', '.join(sorted(registry_names))}"
                    )
            elif "class" in step:
                if step["class"] not in known:
                    raise UnsafeCheckpointError(
                        f"{path}: step {i} names the class {step['class']!r}, which is not a registered LeRobot "
                        "processor step; refusing to import it (a checkpoint must not choose code to run)"
                    )
            else:
                raise UnsafeCheckpointError(f"{path}: step {i} has neither 'registry_name' nor 'class'")
