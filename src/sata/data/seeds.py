"""Disjoint seed ranges: episodes recorded for training, episodes rolled out to choose a checkpoint and
episodes rolled out for the reported evaluation never share an initial state (``../shared/notes/style.md``
item 7).

Collection uses seeds ``[0, EVALUATION_SEED_START)``, evaluation ``[EVALUATION_SEED_START,
VALIDATION_SEED_START)``, validation (checkpoint selection, ``sata select``) ``[VALIDATION_SEED_START,
SEED_LIMIT)``. A request for ``n`` seeds from ``start`` is an offset inside its range; one that would run past
the range's end is an error instead of silently wrapping into the next range.
"""

from __future__ import annotations

COLLECTION_SEED_START = 0
EVALUATION_SEED_START = 1_000_000
# Rollouts that choose among a run's checkpoints: never the seeds its reported evaluation uses.
VALIDATION_SEED_START = 1_000_000_000
SEED_LIMIT = 2**31 - 1  # gymnasium/numpy seeds must fit a non-negative int32 for some backends


class SeedRangeError(ValueError):
    """A seed request that would leave its range (and so could overlap the other one)."""


def _seeds(kind: str, first: int, end: int, n: int, start: int) -> range:
    if n < 0:
        raise SeedRangeError(f"{kind} seeds: n must be >= 0, got {n}")
    if start < 0:
        raise SeedRangeError(f"{kind} seeds: start is an offset into the {kind} range and must be >= 0, got {start}")
    lo, hi = first + start, first + start + n
    if hi > end:
        raise SeedRangeError(
            f"{kind} seeds {lo}..{hi - 1} would leave the {kind} range [{first}, {end}); "
            f"at most {end - first - start} seeds are left from offset {start}"
        )
    return range(lo, hi)


def collection_seeds(n: int, start: int = 0) -> range:
    """Seeds ``start .. start + n - 1`` of the collection range (expert demonstrations)."""
    return _seeds("collection", COLLECTION_SEED_START, EVALUATION_SEED_START, n, start)


def evaluation_seeds(n: int, start: int = 0) -> range:
    """Seeds ``EVALUATION_SEED_START + start ..`` of the evaluation range (policy rollouts)."""
    return _seeds("evaluation", EVALUATION_SEED_START, VALIDATION_SEED_START, n, start)


def validation_seeds(n: int, start: int = 0) -> range:
    """Seeds ``VALIDATION_SEED_START + start ..`` of the validation range (rollouts that choose a checkpoint)."""
    return _seeds("validation", VALIDATION_SEED_START, SEED_LIMIT, n, start)


def seed_kind(seed: int) -> str:
    """'collection', 'evaluation' or 'validation': the range ``seed`` belongs to."""
    if not 0 <= seed < SEED_LIMIT:
        raise SeedRangeError(f"seed {seed} is outside [0, {SEED_LIMIT})")
    if seed < EVALUATION_SEED_START:
        return "collection"
    return "evaluation" if seed < VALIDATION_SEED_START else "validation"


def check_collection_seed(seed: int) -> int:
    """``seed``, or an error if it is not a collection seed."""
    if seed_kind(seed) != "collection":
        raise SeedRangeError(f"seed {seed} is an evaluation seed (>= {EVALUATION_SEED_START}); never record it")
    return seed
