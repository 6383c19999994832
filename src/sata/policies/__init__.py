"""Act: policies. ``sata`` is the paper's policy family (ACT + spatially-anchored tactile tokens)."""
