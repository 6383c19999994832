"""Time a LeRobot sample through the frame cache, with and without its numeric-column cache.

    .venv/bin/python scripts/sample_bench.py DATASET_ROOT [REPO_ID]

640 random samples with a 20-step action chunk (the cpu preset's), alternating the two readers in one process,
three repeats each; prints ms a sample (docs/benchmarks.md, session 5).
"""

import sys
import time

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from sata.data import cache
from sata.experiments import train_entry

root, repo_id = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "local/sata_card_slide")
train_entry.install()
delta = {"action": [i / 30 for i in range(20)], "observation.state": [0.0]}
ds = LeRobotDataset(repo_id, root=root, delta_timestamps=delta)
assert cache.attach_frame_cache(ds), "the frame cache did not attach (see the log)"
idx = np.random.default_rng(0).integers(0, len(ds), 640).tolist()
columns = ds.reader._column_cache
for _ in range(3):
    for mode in ("columns", "arrow"):
        ds.reader._column_cache = columns if mode == "columns" else {}
        ds.reader._rest_view = None
        ds[0]
        t = time.perf_counter()
        for i in idx:
            ds[i]
        print(f"{mode:8s} {(time.perf_counter() - t) / len(idx) * 1e3:.3f} ms a sample")
