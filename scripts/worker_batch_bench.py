"""CPU time of one DataLoader worker's batch with the frame cache (docs/benchmarks.md, session 17): 64 random
samples with a 20-step action chunk, collated, with the session-17 changes switched on and off on one cached
dataset: float32 images and LeRobot's per-sample episode row ("before"), uint8 images, cached episode bounds,
both ("after"). Prints the median of ``--batches`` batches for each, per round.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/worker_batch_bench.py DATASET_ROOT [--rounds 3] [--batches 15]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.data import default_collate


def main() -> None:
    from lerobot.datasets import LeRobotDataset

    from sata.data import cache

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batches", type=int, default=15)
    args = ap.parse_args()
    ds = LeRobotDataset("local/bench", root=args.root, delta_timestamps={"action": [i / 30 for i in range(20)]})
    if not cache.attach_frame_cache(ds, force=True):
        raise SystemExit(f"{args.root}: the frame cache does not apply to this dataset")
    reader, bounds = ds.reader, cache.episode_bounds(ds.meta)
    gen = torch.Generator().manual_seed(0)

    def batch_ms() -> float:
        times = []
        for _ in range(args.batches):
            idx = torch.randint(0, len(ds), (64,), generator=gen).tolist()
            t0 = time.process_time()
            default_collate([ds[i] for i in idx])
            times.append(time.process_time() - t0)
        return sorted(times)[len(times) // 2] * 1e3

    variants = {"before": (False, None), "uint8": (True, None), "bounds": (False, bounds), "after": (True, bounds)}
    results: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, (uint8, eb) in variants.items():
            reader._uint8_images, reader._episode_bounds = uint8, eb
            results[name].append(batch_ms())
    print(f"{len(ds)} frames, {len(cache.cacheable_keys(ds))} cached image keys; CPU ms per batch of 64")
    for name, v in results.items():
        print(f"{name:8s} median {sorted(v)[len(v) // 2]:6.1f}   rounds {' '.join(f'{x:.1f}' for x in v)}")


if __name__ == "__main__":
    main()
