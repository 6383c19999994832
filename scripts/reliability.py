"""Faults injected into `sata collect` and into training, N times each: how many were survived with nothing
lost, how many got a clear error (issue 14's reliability figure; docs/reliability.md).

    PYTHONPATH=src python scripts/reliability.py --n 5 [--faults ...] [--json out.json]

It records with the fake env of tests/fake_env.py (everything it emits is a pure function of (seed, step), so
every frame read back can be checked), 3 episodes of 8 steps. Faults:
- sigint, sigkill: the signal at a uniformly random moment of a collection run in a child process;
- enospc: a full disk (pyarrow's ENOSPC error) at a random data-parquet write inside LeRobot's save_episode;
- truncate, flip: a random committed file (data or episode-index parquet, info.json, stats.json,
  tasks.parquet, meta/sata.json) cut to half, or 16 of its bytes flipped, after 2 episodes.
After each fault the same collection is rerun to 3 episodes. Survived: the rerun ends with 3 episodes, seeds
0, 1, 2, every frame as emitted. Clear error: the rerun refused in one line (a ValueError naming the file).
Other: anything else (a traceback, or a dataset that does not read back as recorded).

Training faults (a `sata benchmark` run's training step, ``sata.experiments.steps.train_run``: real
`lerobot-train`, `sata` at the cpu preset with chunks of 8, batch 2, 30 steps, a checkpoint every 6, on a tiny
LeRobot dataset of 2 episodes x 20 random frames):
- train-sigint, train-sigkill: the signal to the process running train_run at a uniformly random moment
  between the first checkpoint's appearance and the end of an uninterrupted run (measured first); SIGKILL
  leaves lerobot-train to die by PR_SET_PDEATHSIG, wherever it is (inside a checkpoint write included);
- ckpt-truncate, ckpt-flip: after a run stopped at step 18, one random file of its newest checkpoint cut to
  half, or 16 of its bytes flipped.
After each fault train_run is called again to step 30. Survived: it ends at step 30 with an intact checkpoint
that SataPolicy.from_pretrained loads, having resumed from the newest checkpoint that was intact before the
rerun (for damage: the one before the damaged one). Other: a traceback, a restart from an older checkpoint
than the newest intact one, or a final checkpoint that does not load.

Evaluation faults (`sata eval --json`, which keeps each finished episode beside its JSON until it is written;
a `sata benchmark` evaluation step does the same): a `sata`-preset checkpoint trained 30 steps on a tiny
dataset shaped like card_slide's head camera, tactile pads and state whose actions are its states plus 1 mrad
of noise (so the policy barely moves), rolled out on 8 card_slide episodes:
- eval-sigint, eval-sigkill: the signal at a uniformly random moment after the run's first episode is kept,
  within the time an uninterrupted `sata eval` took from its first kept episode to its last (timed first),
  then the same command again (it reports how many episodes it resumed).
Survived: the rerun exits 0 and its JSON holds the records of an uninterrupted run (wall-clock times aside),
with the progress file gone. Other: anything else.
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


def _corrupt(path: Path, truncate: bool, rng: random.Random) -> None:
    """Cuts ``path`` to half its size, or flips 16 of its bytes in its middle half (same size)."""
    data = bytearray(path.read_bytes())
    if truncate:
        path.write_bytes(bytes(data[: len(data) // 2]))
        return
    for _ in range(16):
        i = rng.randrange(len(data) // 4, max(len(data) // 4 + 1, 3 * len(data) // 4))
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _damage(root: Path, how: str, rng: random.Random) -> str:
    from sata.data.collect import SATA_META, load_collection_metadata

    _collect(root, EPISODES - 1)
    commit = load_collection_metadata(root)["commit"]
    targets = [*commit["files"], *commit["snapshot"], SATA_META]
    _corrupt(root / rng.choice(targets), how == "truncate", rng)
    return _rerun(root)


TRAIN_STEPS, TRAIN_EVERY = 30, 6


def _tiny_dataset(root: Path) -> None:
    from test_lerobot_plugin import make_tiny_dataset

    make_tiny_dataset(root)


def _train_config(data: Path, steps: int = TRAIN_STEPS) -> dict:
    return {"task": "tiny", "method": "sata", "size": "cpu", "seed": 0, "steps": steps, "batch_size": 2,
            "lr": 1e-4, "device": "cpu", "checkpoints": steps // TRAIN_EVERY, "train_threads": 1,
            "dataset": {"root": str(data), "repo_id": "local/sata_tiny"},
            "policy_overrides": {"chunk_size": 8, "n_action_steps": 4}}  # fmt: skip


TRAIN_CHILD = """
import json, sys
from pathlib import Path
from sata.experiments.steps import train_run
Path(sys.argv[1]).mkdir(parents=True, exist_ok=True)
train_run(Path(sys.argv[1]), json.loads(sys.argv[2]))
"""


def _trainings_of(rdir: Path) -> bool:
    """Whether a process still runs with ``rdir`` on its command line (a lerobot-train dying after its parent)."""
    out = subprocess.run(["pgrep", "-f", str(rdir)], capture_output=True, text=True)
    return bool(out.stdout.strip())


def _intact_step(rdir: Path) -> int:
    from sata.experiments.steps import last_checkpoint

    have = last_checkpoint(rdir / "train") if (rdir / "train").exists() else None
    return have[1] if have else 0


def _train_rerun(rdir: Path, data: Path, expect_start: int) -> str:
    """train_run again to TRAIN_STEPS; classifies the outcome."""
    import re

    from sata.experiments.steps import last_checkpoint, train_run

    try:
        train_run(rdir, _train_config(data))
        model, step = last_checkpoint(rdir / "train")
        from sata.policies.sata import SataPolicy

        SataPolicy.from_pretrained(model)
    except ValueError as e:
        return "clear error" if "\n" not in str(e) else "other"
    except Exception as e:
        print(f"[{rdir.name}] other: {type(e).__name__}: {str(e)[:300]}", file=sys.stderr)
        return "other"
    starts = [int(m) for m in re.findall(r"session start_step=(\d+)", (rdir / "train.log").read_text())]
    if step == TRAIN_STEPS and (expect_start >= TRAIN_STEPS or (starts and starts[-1] == expect_start)):
        # (a signal after the run's end leaves nothing to resume: the rerun just finds it)
        print(f"[{rdir.name}] survived; " + (f"the rerun resumed from step {expect_start}" if expect_start <
              TRAIN_STEPS else "the interrupted run had already finished"))  # fmt: skip
        return "survived"
    print(f"[{rdir.name}] other: ended at step {step}, resumed from {starts[-1:]}, expected {expect_start}",
          file=sys.stderr)
    return "other"


def _train_signal(rdir: Path, data: Path, sig: int, rng: random.Random, window: tuple[float, float]) -> str:
    import json

    proc = subprocess.Popen([sys.executable, "-c", TRAIN_CHILD, str(rdir), json.dumps(_train_config(data))],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    time.sleep(rng.uniform(*window))
    proc.send_signal(sig)
    proc.wait()
    deadline = time.monotonic() + 60
    while _trainings_of(rdir) and time.monotonic() < deadline:
        time.sleep(0.2)
    return _train_rerun(rdir, data, _intact_step(rdir))


def _train_damage(rdir: Path, data: Path, how: str, rng: random.Random, base: Path) -> str:
    import json

    from sata.utils.checkpoints import MANIFEST, resume_point

    shutil.copytree(base, rdir, symlinks=True)  # a run stopped at step 18 (checkpoints 6, 12, 18)
    newest, _ = resume_point(rdir / "train" / "checkpoints")
    files = sorted(json.loads((newest / MANIFEST).read_text())["files"])
    _corrupt(newest / rng.choice(files), how == "ckpt-truncate", rng)
    return _train_rerun(rdir, data, int(newest.name) - TRAIN_EVERY)


EVAL_EPISODES = 8


def _eval_cmd(ckpt: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "sata.cli", "eval", "--policy", str(ckpt), "--task", "card_slide",
            "--episodes", str(EVAL_EPISODES), "--json", str(out)]  # fmt: skip


def _records(path: Path) -> list[dict]:
    import json

    records = json.loads(path.read_text())["episode_records"]
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def _kept(progress: Path) -> int:
    try:
        return max(0, len(progress.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _timed_eval(ckpt: Path, out: Path) -> tuple[float, float]:
    """Runs `sata eval` uninterrupted; returns when (s) its first and its last episode were kept."""
    from sata.eval.progress import progress_path_for

    t0, times = time.perf_counter(), {}
    proc = subprocess.Popen(_eval_cmd(ckpt, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    progress = progress_path_for(out)
    while proc.poll() is None:
        times.setdefault(_kept(progress), time.perf_counter() - t0)
        time.sleep(0.01)
    if proc.returncode != 0 or len(times) < 2:
        raise RuntimeError(f"the uninterrupted sata eval failed (exit {proc.returncode}, kept {sorted(times)})")
    return times.get(1, 0.0), times[max(times)]


def _eval_signal(root: Path, ckpt: Path, sig: int, rng: random.Random, window: tuple[float, float],
                 reference: list[dict]) -> str:  # fmt: skip
    from sata.eval.progress import progress_path_for

    root.mkdir(parents=True)
    out = root / "eval.json"
    proc = subprocess.Popen(_eval_cmd(ckpt, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    progress = progress_path_for(out)  # from this run's first kept episode, as long as the rest took uninterrupted
    while proc.poll() is None and _kept(progress) < 1:
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, window[1] - window[0]))
    proc.send_signal(sig)
    proc.wait()
    rerun = subprocess.run(_eval_cmd(ckpt, out), capture_output=True, text=True)
    if rerun.returncode != 0:
        print(f"[{root.name}] other: rerun exit {rerun.returncode}: {rerun.stderr[-300:]}", file=sys.stderr)
        return "other"
    if _records(out) != reference or progress_path_for(out).exists():
        print(f"[{root.name}] other: records differ from the uninterrupted run's, or progress left", file=sys.stderr)
        return "other"
    import json

    resumed = json.loads(out.read_text())["resumed_episodes"]
    print(f"[{root.name}] survived; the rerun resumed {resumed} of {EVAL_EPISODES} episodes")
    return "survived"


FAULTS = ("sigint", "sigkill", "enospc", "truncate", "flip", "train-sigint", "train-sigkill", "ckpt-truncate",
          "ckpt-flip", "eval-sigint", "eval-sigkill")  # fmt: skip
TRAIN_FAULTS = FAULTS[5:9]
EVAL_FAULTS = FAULTS[9:]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5, help="injections per fault")
    ap.add_argument("--faults", nargs="+", choices=FAULTS, default=list(FAULTS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the counts here")
    args = ap.parse_args()
    # A program started in the background by a non-interactive shell (`nohup ... &`) inherits SIGINT ignored, and
    # so would every child it starts: the sigint faults would then be no-ops. Python's own handler is reset to
    # the default on exec, so the children get a KeyboardInterrupt as a user's Ctrl-C gives one.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="sata-reliability-"))
    try:
        run_s = 0.0
        if {"sigint", "sigkill"} & set(args.faults):  # how long one child run takes: the window for the signal
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", CHILD.format(tests=TESTS, episodes=EPISODES, repo=REPO,
                            root=str(work / "timing"), steps=STEPS)], check=True, capture_output=True)  # fmt: skip
            run_s = time.perf_counter() - t0
        window, base, data = (0.0, 0.0), None, work / "tiny_data"
        if set(TRAIN_FAULTS) & set(args.faults):
            import json

            from sata.experiments.steps import train_run

            _tiny_dataset(data)
        if {"train-sigint", "train-sigkill"} & set(args.faults):  # the window: first checkpoint to the end
            rdir = work / "train-timing"
            t0 = time.perf_counter()
            proc = subprocess.Popen([sys.executable, "-c", TRAIN_CHILD, str(rdir), json.dumps(_train_config(data))],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
            first = None
            while proc.poll() is None:
                if first is None and _intact_step(rdir) > 0:
                    first = time.perf_counter() - t0
                time.sleep(0.1)
            window = (first or 0.0, time.perf_counter() - t0)
        if {"ckpt-truncate", "ckpt-flip"} & set(args.faults):
            base = work / "train-base"
            base.mkdir(parents=True)
            train_run(base, {**_train_config(data), "keep_checkpoints": True})  # to 30, then cut back to 18
            ckpts = base / "train" / "checkpoints"
            from sata.utils.checkpoints import point_last_at

            for step in (24, 30):
                shutil.rmtree(ckpts / f"{step:06d}")
            point_last_at(ckpts / "000018")
        eval_window, ckpt, reference = (0.0, 0.0), None, None
        if set(EVAL_FAULTS) & set(args.faults):  # a checkpoint that fits card_slide, and an uninterrupted run
            import json

            from test_lerobot_plugin import make_tiny_dataset

            from sata.experiments.steps import last_checkpoint, train_run

            make_tiny_dataset(work / "eval_data", head_hw=(64, 64), hold=True)
            config = {**_train_config(work / "eval_data"), "checkpoints": 1}
            (work / "eval-train").mkdir()
            train_run(work / "eval-train", config)
            ckpt, _ = last_checkpoint(work / "eval-train" / "train")
            eval_window = _timed_eval(ckpt, work / "eval-reference.json")
            reference = _records(work / "eval-reference.json")
            print(f"uninterrupted sata eval: first episode kept after {eval_window[0]:.1f} s, the last after "
                  f"{eval_window[1]:.1f} s; {[r['end_event'] for r in reference]}")  # fmt: skip
        counts = {}
        for fault in args.faults:
            tally = {"survived": 0, "clear error": 0, "other": 0}
            for k in range(args.n):
                root = work / f"{fault}-{k}"
                if fault in ("sigint", "sigkill"):
                    sig = signal.SIGINT if fault == "sigint" else signal.SIGKILL
                    outcome = _signal(root, sig, rng, run_s)
                elif fault in ("train-sigint", "train-sigkill"):
                    sig = signal.SIGINT if fault == "train-sigint" else signal.SIGKILL
                    outcome = _train_signal(root, data, sig, rng, window)
                elif fault in ("ckpt-truncate", "ckpt-flip"):
                    outcome = _train_damage(root, data, fault, rng, base)
                elif fault in EVAL_FAULTS:
                    sig = signal.SIGINT if fault == "eval-sigint" else signal.SIGKILL
                    outcome = _eval_signal(root, ckpt, sig, rng, eval_window, reference)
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

        atomic_write_json(args.json, {"n": args.n, "seed": args.seed, "child_run_s": run_s,
                                      "train_signal_window_s": list(window), "eval_signal_window_s": list(eval_window),
                                      "counts": counts})  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
