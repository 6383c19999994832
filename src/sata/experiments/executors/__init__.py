"""Executors: the engines that run a benchmark's plan (``sata.experiments.plan``) step by step
(``sata.experiments.steps``). ``local`` runs everything one after another in this process, as ``sata benchmark``
always did; ``ray`` makes every step a Ray task (``sata benchmark --executor ray``).

Adding one (SLURM through submitit, say) is one module in this package defining ``EXECUTOR``: a subclass of
``Executor`` with a ``name`` and a ``run``; ``executor_names()`` finds it and the command line offers it. An
executor only schedules: the steps, the run folders and their resume are the same for all of them, so a
benchmark started under one executor can be resumed under another.
"""

from __future__ import annotations

import abc
import importlib
import math
import pkgutil
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import ClassVar

from sata.experiments.plan import BenchmarkConfig, RunSpec
from sata.experiments.progress import Estimator, Progress, StepClock  # noqa: F401  (for executors)
from sata.experiments.steps import steps_for


@dataclass
class Outcome:
    """What an executor returns: the datasets it made ready and one result per run, in plan order:
    {key, dir, status: "ran" | "skipped" | "failed", train_wall_s (ran), error (failed)}."""

    datasets: list[dict]
    results: list[dict] = field(default_factory=list)


class Executor(abc.ABC):
    name: ClassVar[str]

    @abc.abstractmethod
    def run(self, cfg: BenchmarkConfig, runs: list[RunSpec], prog: Progress, est: Estimator) -> Outcome:
        """Collects the datasets ``runs`` need, then trains and evaluates every run (unless
        ``cfg.collect_only``), reporting through ``prog`` and refining ``est`` as steps finish."""

    def describe(self) -> str:
        return self.name


def _modules() -> dict[str, type[Executor]]:
    found = {}
    for info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{info.name}")
        cls = getattr(module, "EXECUTOR", None)
        if cls is not None:
            found[cls.name] = cls
    return found


def executor_names() -> tuple[str, ...]:
    """The executors of this package, ``local`` first."""
    names = sorted(_modules())
    return tuple(sorted(names, key=lambda n: n != "local"))


def make_executor(name: str, **options) -> Executor:
    """The executor called ``name`` with its ``options`` (ray: ``address``, ``num_cpus``); a ValueError listing
    the known executors or the options it takes otherwise."""
    known = _modules()
    if name not in known:
        raise ValueError(f"unknown executor {name!r}; known executors: {', '.join(executor_names())}")
    try:
        return known[name](**options)
    except TypeError as e:
        raise ValueError(f"executor {name!r}: {e}") from None


def estimate_remaining(cfg: BenchmarkConfig, est: Estimator, frames: Iterable[int], runs_left: int,
                       datasets_left: int, parallel: float = 1.0) -> float:  # fmt: skip
    """Seconds left: ``datasets_left`` collections and ``runs_left`` runs (training and evaluation), with
    ``parallel`` of them at a time."""
    frames = list(frames) or [cfg.demos * 70]  # ~70 frames a demonstration
    guess_steps = cfg.steps or steps_for(cfg.epochs, sum(frames) / len(frames), cfg.batch_size)
    total = datasets_left * cfg.demos * est.demo_s + runs_left * est.run_s(guess_steps, cfg.batch_size,
                                                                          cfg.rollouts_per_run)  # fmt: skip
    return total / max(1.0, parallel) if not math.isnan(total) else total
