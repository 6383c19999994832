"""Recording expert demonstrations into LeRobot v3 datasets, and the seed ranges of collection, evaluation and
validation."""

from sata.data.seeds import (
    COLLECTION_SEED_START,
    EVALUATION_SEED_START,
    VALIDATION_SEED_START,
    SeedRangeError,
    collection_seeds,
    evaluation_seeds,
    seed_kind,
    validation_seeds,
)

__all__ = [
    "COLLECTION_SEED_START",
    "EVALUATION_SEED_START",
    "VALIDATION_SEED_START",
    "SeedRangeError",
    "collection_seeds",
    "evaluation_seeds",
    "seed_kind",
    "validation_seeds",
]
