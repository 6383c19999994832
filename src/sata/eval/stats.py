"""Confidence intervals for the episode metrics: Wilson's score interval for rates (SR, FC), a t interval
for mean completion time and graded progress; end-event counts; the exact sign test of paired outcomes."""

from __future__ import annotations

import math
import statistics
from collections import Counter

from scipy import stats


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate; (nan, nan) for n = 0."""
    if n == 0:
        return (math.nan, math.nan)
    z = stats.norm.ppf(0.5 + confidence / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # The bounds are exactly 0 with no success and 1 with no failure (rounding leaves ~1e-17 otherwise).
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def mean_interval(values: list[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high) with Student's t interval; the interval is nan with fewer than two values."""
    if not values:
        return (math.nan, math.nan, math.nan)
    mean = statistics.fmean(values)
    if len(values) < 2:
        return (mean, math.nan, math.nan)
    half = stats.t.ppf(0.5 + confidence / 2, len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return (mean, mean - half, mean + half)


def end_event_counts(episodes: list[dict]) -> dict[str, int] | None:
    """event -> number of episodes that ended with it, sorted by name; None without records or end events."""
    if not episodes or not all("end_event" in e for e in episodes):
        return None
    return dict(sorted(Counter(str(e["end_event"]) for e in episodes).items()))


def summarize(episodes: list[dict], confidence: float = 0.95) -> dict:
    """SR, FC (rates with Wilson intervals), completion time over successes and graded progress over all
    episodes (means with t intervals), and how the episodes ended (``end_events``: event -> count). Progress
    and end events are left out when the records lack them."""
    n = len(episodes)
    sr = sum(bool(e["is_success"]) for e in episodes)
    fc = sum(bool(e["first_contact_success"]) for e in episodes)
    times = [float(e["completion_time_s"]) for e in episodes if e["is_success"]]
    t_mean, t_lo, t_hi = mean_interval(times, confidence)
    extra: dict = {}
    if episodes and all("progress" in e for e in episodes):
        p_mean, p_lo, p_hi = mean_interval([float(e["progress"]) for e in episodes], confidence)
        if len(episodes) >= 2:
            p_lo, p_hi = max(0.0, p_lo), min(1.0, p_hi)
        extra.update({"progress": p_mean, "progress_ci": [p_lo, p_hi]})
    if (events := end_event_counts(episodes)) is not None:
        extra["end_events"] = events
    return {
        "episodes": n,
        "success_rate": sr / n if n else math.nan,
        "success_rate_ci": list(wilson_interval(sr, n, confidence)),
        "first_contact_success_rate": fc / n if n else math.nan,
        "first_contact_success_rate_ci": list(wilson_interval(fc, n, confidence)),
        "completion_time_s": t_mean,
        "completion_time_s_ci": [t_lo, t_hi],
        **extra,
        "confidence": confidence,
    }


def sign_test_p(a: int, b: int) -> float:
    """Two-sided exact sign test (McNemar's exact test) of ``a`` discordant pairs one way against ``b`` the
    other: ``min(1, 2 * P[X <= min(a, b)])`` for X ~ Binomial(a + b, 1/2); 1.0 with no discordant pair."""
    n, k = a + b, min(a, b)
    return 1.0 if n == 0 else min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)
