"""Faults injected into `sata collect`, N times each: how many were survived with nothing lost, how many got a
clear error (issue 14's reliability figure; docs/reliability.md).

    PYTHONPATH=src python scripts/reliability.py --n 5 [--json out.json]

It records with the fake env of tests/fake_env.py (everything it emits is a pure function of (seed, step), so
every frame read back can be checked), 3 episodes of 8 steps. Faults:
- sigint, sigkill: the signal at a uniformly random moment of a collection run in a child process;
- enospc: a full disk (pyarrow's ENOSPC error) at a random data-parquet write inside LeRobot's save_episode;
- truncate, flip: a random committed file (data or episode-index parquet, info.json, stats.json,
  tasks.parquet, meta/sata.json) cut to half, or 16 of its bytes flipped, after 2 episodes.
After each fault the same collection is rerun to 3 episodes. Survived: the rerun ends with 3 episodes, seeds
0, 1, 2, every frame as emitted. Clear error: the rerun refused in one line (a ValueError naming the file).
Other: anything else (a traceback, or a dataset that does not read back as recorded).
"""

from __future__ import annotations

import argparse
import errno
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TESTS = str(Path(__file__).resolve().parents[1] / "tests")
sys.path.insert(0, TESTS)
REPO, EPISODES, STEPS = "local/fake", 3, 8
CHILD = """
import sys
sys.path.insert(0, {tests!r})
from fake_env import factory
from sata.data.collect import collect
collect("usb_insert", {episodes}, {root!r}, env_factory=factory(steps={steps}), repo_id={repo!r}, progress=False)
"""


def _collect(root: Path, episodes: int = EPISODES) -> None:
    from fake_env import factory

    from sata.data.collect import collect

    collect("usb_insert", episodes, root, env_factory=factory(steps=STEPS), repo_id=REPO, progress=False)


def _reads_as_recorded(root: Path) -> bool:
    import numpy as np
    import torch
    from fake_env import expected_action, expected_obs
    from lerobot.datasets import LeRobotDataset

    from sata.data.collect import load_collection_metadata

    try:
        if [e["seed"] for e in load_collection_metadata(root)["episodes"]] != list(range(EPISODES)):
            return False
        ds = LeRobotDataset(REPO, root=root)
        if ds.num_episodes != EPISODES or len(ds) != EPISODES * STEPS:
            return False
        for i in range(len(ds)):
            item = ds[i]
            seed, t = int(item["episode_index"]), int(item["frame_index"])
            obs = expected_obs(seed, t)
            if not np.array_equal(item["action"].numpy(), expected_action(seed, t)):
                return False
            for key, value in obs.items():
                got = item[key].numpy() if key == "observation.state" else (
                    (item[key].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy())  # fmt: skip
                if not np.array_equal(got, value):
                    return False
    except Exception:
        return False
    return True


def _rerun(root: Path) -> str:
    """Reruns the collection and classifies the outcome."""
    try:
        _collect(root)
    except ValueError as e:
        return "clear error" if "\n" not in str(e) else "other"
    except Exception:
        return "other"
    return "survived" if _reads_as_recorded(root) else "other"


def _signal(root: Path, sig: int, rng: random.Random, run_s: float) -> str:
    code = CHILD.format(tests=TESTS, episodes=EPISODES, root=str(root), steps=STEPS, repo=REPO)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(rng.uniform(0, run_s))
    proc.send_signal(sig)
    proc.wait()
    return _rerun(root)


def _enospc(root: Path, rng: random.Random) -> str:
    import pyarrow.parquet as pq

    original = pq.ParquetWriter.write_table
    fail_at, calls = rng.randint(1, EPISODES), [0]

    def write_table(self, *args, **kwargs):
        if "/data/" in str(self.where):
            calls[0] += 1
            if calls[0] == fail_at:
                raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")
        return original(self, *args, **kwargs)

    pq.ParquetWriter.write_table = write_table
    try:
        _collect(root)
        return "other"  # the fault did not surface
    except OSError as e:
        if e.errno != errno.ENOSPC:
            return "other"
    except Exception:
        return "other"
    finally:
        pq.ParquetWriter.write_table = original
    return _rerun(root)


def _damage(root: Path, how: str, rng: random.Random) -> str:
    from sata.data.collect import SATA_META, load_collection_metadata

    _collect(root, EPISODES - 1)
    commit = load_collection_metadata(root)["commit"]
    targets = [*commit["files"], *commit["snapshot"], SATA_META]
    path = root / rng.choice(targets)
    data = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    else:
        for _ in range(16):
            i = rng.randrange(len(data) // 4, max(len(data) // 4 + 1, 3 * len(data) // 4))
            data[i] ^= 0xFF
        path.write_bytes(bytes(data))
    return _rerun(root)


FAULTS = ("sigint", "sigkill", "enospc", "truncate", "flip")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5, help="injections per fault")
    ap.add_argument("--faults", nargs="+", choices=FAULTS, default=list(FAULTS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the counts here")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="sata-reliability-"))
    try:
        run_s = 0.0
        if {"sigint", "sigkill"} & set(args.faults):  # how long one child run takes: the window for the signal
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", CHILD.format(tests=TESTS, episodes=EPISODES, repo=REPO,
                            root=str(work / "timing"), steps=STEPS)], check=True, capture_output=True)  # fmt: skip
            run_s = time.perf_counter() - t0
        counts = {}
        for fault in args.faults:
            tally = {"survived": 0, "clear error": 0, "other": 0}
            for k in range(args.n):
                root = work / f"{fault}-{k}"
                if fault in ("sigint", "sigkill"):
                    sig = signal.SIGINT if fault == "sigint" else signal.SIGKILL
                    outcome = _signal(root, sig, rng, run_s)
                elif fault == "enospc":
                    outcome = _enospc(root, rng)
                else:
                    outcome = _damage(root, fault, rng)
                tally[outcome] += 1
                shutil.rmtree(root, ignore_errors=True)
            counts[fault] = tally
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("| fault | runs | survived, nothing lost | clear error | other |\n|---|---|---|---|---|")
    for fault, t in counts.items():
        print(f"| {fault} | {args.n} | {t['survived']} | {t['clear error']} | {t['other']} |")
    if args.json:
        from sata.utils.io import atomic_write_json

        atomic_write_json(args.json, {"n": args.n, "seed": args.seed, "child_run_s": run_s, "counts": counts})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
