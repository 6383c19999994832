"""Repeated timing of a callable with medians and percentiles."""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable

import torch


def time_ms(
    fn: Callable[[], object], warmup: int = 10, min_repeats: int = 30, max_repeats: int = 500, budget_s: float = 2.0
) -> dict[str, float]:
    """Runs ``fn`` ``warmup`` times, then repeats it until ``max_repeats`` or ``budget_s`` (at least
    ``min_repeats``); returns the median, 10th and 90th percentiles in milliseconds."""
    for _ in range(warmup):
        fn()
    samples: list[float] = []
    start = time.perf_counter()
    while len(samples) < max_repeats and (len(samples) < min_repeats or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    samples.sort()
    q = statistics.quantiles(samples, n=10) if len(samples) > 1 else [samples[0]] * 9
    return {"ms_median": statistics.median(samples), "ms_p10": q[0], "ms_p90": q[-1], "repeats": len(samples)}


def environment() -> dict[str, object]:
    """What the figures were measured on."""
    return {
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": _cpu_name(),
    }


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
