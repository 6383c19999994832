"""Progress and time estimates of a benchmark: which run, k of n, elapsed and ETA, printed as it goes."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field


def _hms(s: float) -> str:
    if s != s or s == math.inf:
        return "?"
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


@dataclass
class Estimator:
    """Time estimates, first from priors measured on the 2-core development machine, then from this run."""

    step_s: float = 1.1  # one cpu-preset step at batch 64 on one thread, data loading included (0.45 s at 32)
    train_startup_s: float = 16.0  # lerobot-train's imports, dataset and policy creation
    eval_episode_s: float = 3.0  # a failing 8 s episode: 240 control steps with both cameras, policy calls
    eval_startup_s: float = 8.0
    demo_s: float = 2.0  # one expert demonstration recorded (5 per LeRobot writer session)
    measured: dict = field(default_factory=lambda: {"step": [], "eval": [], "demo": []})

    def note(self, kind: str, per_unit_s: float) -> None:
        self.measured[kind].append(per_unit_s)
        avg = sum(self.measured[kind]) / len(self.measured[kind])
        setattr(self, {"step": "step_s", "eval": "eval_episode_s", "demo": "demo_s"}[kind], avg)

    def run_s(self, steps: int, batch: int, episodes: int) -> float:
        return (self.train_startup_s + steps * self.step_s * max(batch, 8) / 64 + self.eval_startup_s
                + episodes * self.eval_episode_s)  # fmt: skip


class Progress:
    """Which run, k of n, elapsed and ETA, printed as the benchmark goes (one line per phase, and every
    ``every_s`` seconds during training)."""

    def __init__(self, total: int, print_fn: Callable[[str], None] = print, every_s: float = 15.0,
                 budget_s: float | None = None):  # fmt: skip
        self.total, self.print, self.every_s, self.budget_s = total, print_fn, every_s, budget_s
        self.t0 = time.perf_counter()
        self.k = 0
        self.remaining_s = math.nan
        self._last = 0.0

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0

    def say(self, what: str, key: str | None = None, force: bool = True, k: int | None = None) -> None:
        """Prints ``what`` under run ``k`` (default: the current one) of ``key``, or under ``[benchmark]``."""
        now = time.perf_counter()
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        head = f"[{self.k if k is None else k}/{self.total} {key}]" if key else "[benchmark]"
        eta = f"ETA {_hms(self.remaining_s)}"
        if self.budget_s:
            eta += f" (budget {_hms(self.budget_s)}, {_hms(self.budget_s - self.elapsed_s)} left)"
        self.print(f"{head} {what} | elapsed {_hms(self.elapsed_s)} | {eta}")




class StepClock:
    """The step time of one training so far, from its progress reports, normalised to batch 64 like
    ``Estimator.step_s``; the first steps carry warm-up costs and are left out."""

    def __init__(self, batch_size: int):
        self.scale = max(batch_size, 8) / 64
        self._first: tuple[float, int] | None = None

    def tick(self, done: int) -> float | None:
        """Notes that ``done`` steps are finished now; the step time once it can be told, else None."""
        now = time.perf_counter()
        if self._first is None or (done <= 2 and done > self._first[1]):
            self._first = (now, done)
        elif done >= self._first[1] + 3:
            return (now - self._first[0]) / (done - self._first[1]) / self.scale
        return None
