"""Recording with several processes: ``collect(..., workers=N)`` / ``sata collect --workers N``.

Each worker process runs its own environment and expert and records into its own shard, a complete collection
of its own (the commit record of ``sata.data.collect``, one writer session per ``commit_every`` episodes) in
``.<out>.shards/<k>`` beside ``--out``. When the collection is complete, the shards are merged into ``--out``
with LeRobot's ``aggregate_datasets`` (the frames are copied, not re-encoded) and the shards are removed.

The same episodes as one process. A sequential collection records the first ``episodes`` successes among
the collection seeds ``seed_start, seed_start + 1, ...`` and lists the failures before the last of them. Here
worker k runs the seeds ``seed_start + k, seed_start + k + N, ...`` (skipping those already recorded), and the
main process decides for each finished episode whether it is recorded, listed as failed, or dropped (a seed
past the collection's end, run ahead by a worker): seed s is kept once fewer than ``episodes`` successes can
lie below it, and dropped once ``episodes`` successes do. So the recorded seeds and the failures are exactly
those of ``workers=1``, whatever the timing; only the order of the episodes in the merged dataset differs
(shard by shard: worker 0's episodes in seed order, then worker 1's, ...).

Interruptions. A worker's shard survives anything a sequential collection survives (its last commit is kept,
an episode cut off is rolled back); the rerun of the same command reads every shard's seeds and continues with
the seeds not yet decided, with any number of workers. A run killed during the merge merges again.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import traceback
from multiprocessing.connection import Connection, wait
from pathlib import Path

from sata.data.collect import (
    SATA_META,
    _write_commit,
    load_collection_metadata,
    make_expert_of,
    open_collection,
    publish,
    record_sessions,
    staging_dir,
)
from sata.data.seeds import EVALUATION_SEED_START


def shards_dir(root: Path) -> Path:
    """Where the shards of a parallel collection into ``root`` live until they are merged."""
    return root.parent / f".{root.name}.shards"


class _CoordinatedSeeds:
    """A worker's seed source: asks the main process for the next seed and for each episode's verdict."""

    def __init__(self, conn: Connection):
        self.conn = conn

    def next_seed(self, state: dict, new_eps: list, new_failed: list) -> int | None:
        self.conn.send(("ready",))
        return self.conn.recv()

    def decide(self, seed: int, info: dict) -> str:
        self.conn.send(("result", seed, bool(info.get("is_success", False))))
        return self.conn.recv()


def _worker(conn: Connection, shard_root: Path, task: str, env_factory, env_overrides, want: dict, repo_id: str,
            features: dict, camera_video: bool, kind: str, commit_every: int) -> None:  # fmt: skip
    """One worker process: its env and expert, recording into ``shard_root`` the seeds the main process sends."""
    env = None
    try:
        if env_overrides:
            from sata import envs

            env = envs.make(task, **env_overrides)
        else:
            from sata.data.collect import default_env_factory

            env = (env_factory or default_env_factory)(task)
        state = open_collection(shard_root, want, repo_id, features, camera_video)
        expert = make_expert_of(env, kind, want["expert"].get("dart"))
        record_sessions(env, expert, state, shard_root, features, commit_every, _CoordinatedSeeds(conn))
        conn.send(("stopped",))
    except KeyboardInterrupt:
        pass  # the main process was interrupted too; the shard kept its finished episodes
    except BaseException:
        conn.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()


def _shard_roots(sdir: Path) -> list[Path]:
    return sorted(p for p in sdir.iterdir() if p.is_dir() and (p / SATA_META).exists()) if sdir.is_dir() else []


def collect_parallel(task: str, episodes: int, root: Path, *, want: dict, repo_id: str, features: dict,
                     camera_video: bool, kind: str, workers: int, progress: bool, env_factory=None,
                     env_overrides: dict | None = None, commit_every: int = 1) -> Path:  # fmt: skip
    """``collect`` with ``workers`` processes (see the module docstring); ``root`` holds no collection yet."""
    from tqdm import tqdm

    from sata.data.collect import CollectionMismatchError

    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise CollectionMismatchError(f"{root} is not an empty folder (no {SATA_META}); refusing to write into it")
    sdir = shards_dir(root)
    sdir.mkdir(parents=True, exist_ok=True)
    decided: dict[int, str] = {}  # seed -> "save" | "fail", from the shards' commits and this run's verdicts
    for shard in _shard_roots(sdir):
        state = open_collection(shard, want, repo_id, features, camera_video)  # checks it; rolls back a cut-off
        decided.update({e["seed"]: "save" for e in state["episodes"]})
        decided.update({f["seed"]: "fail" for f in state["failed"]})
    if sum(1 for v in decided.values() if v == "save") > episodes:
        raise ValueError(f"the shards of {root} in {sdir} already hold more than {episodes} episodes")
    start = int(want["seed_start"])
    waiting: dict[int, tuple[Connection, bool]] = {}  # seed -> (its worker, success), awaiting a verdict
    dispatched: set[int] = set()

    def successes_below(s: int) -> int:
        return sum(1 for t, v in decided.items() if t < s and v == "save") + sum(
            1 for t, (_, ok) in waiting.items() if t < s and ok
        )

    def unknown_below(s: int) -> int:
        return sum(1 for t in range(start, s) if t not in decided and t not in waiting)

    def give_verdicts() -> None:
        for s in sorted(waiting):
            conn, ok = waiting[s]
            below = successes_below(s)
            if below >= episodes:
                verdict = "drop"
            elif below + unknown_below(s) < episodes:  # even if every undecided seed below succeeds
                verdict = "save" if ok else "fail"
            else:
                continue
            del waiting[s]
            if verdict != "drop":
                decided[s] = verdict
                if verdict == "save":
                    bar.update(1)
            conn.send(verdict)

    def next_seed(k: int) -> int | None:
        s = start + k
        while s in decided or s in dispatched:
            s += workers
        if s >= EVALUATION_SEED_START or successes_below(s) >= episodes:
            return None
        dispatched.add(s)
        return s

    saved = sum(1 for v in decided.values() if v == "save")
    bar = tqdm(total=episodes, initial=min(saved, episodes), desc=f"{task} ({workers} workers)", unit="ep",
               disable=not progress)  # fmt: skip
    ctx = mp.get_context("spawn")  # no fork: MuJoCo's GL contexts and torch threads do not survive one
    procs, conns = [], {}
    saved_env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per worker (inherited at spawn)
    try:
        for k in range(workers):
            parent, child = ctx.Pipe()
            args = (child, sdir / f"{k:02d}", task, env_factory, env_overrides, want, repo_id, features,
                    camera_video, kind, commit_every)  # fmt: skip
            proc = ctx.Process(target=_worker, args=args, name=f"sata-collect-{k}", daemon=True)
            proc.start()
            child.close()
            procs.append(proc)
            conns[parent] = k
    finally:
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    active = dict(conns)
    try:
        while active:
            for conn in wait(list(active)):
                k = active[conn]
                try:
                    msg = conn.recv()
                except EOFError:
                    raise RuntimeError(f"collection worker {k} exited (code {procs[k].exitcode}) before it finished; "
                                       f"rerun the same command to resume") from None  # fmt: skip
                if msg[0] == "ready":
                    conn.send(next_seed(k))
                elif msg[0] == "result":
                    waiting[msg[1]] = (conn, msg[2])
                elif msg[0] == "stopped":
                    del active[conn]
                elif msg[0] == "error":
                    raise RuntimeError(f"collection worker {k} failed (rerun the same command to resume):\n{msg[1]}")
                give_verdicts()
        for proc in procs:
            proc.join()
    except BaseException:
        for proc in procs:  # a worker cut off mid-episode rolls back to its last commit on the rerun
            proc.join(timeout=20 if not active else 5)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        raise
    finally:
        bar.close()
    saved = sum(1 for v in decided.values() if v == "save")
    if saved < episodes:
        raise RuntimeError(f"{root}: only {saved} of {episodes} episodes before the collection seeds ran out")
    merge_shards(root, sdir, episodes)
    return root


def merge_shards(root: Path, sdir: Path, episodes: int) -> None:
    """Merges the shards in ``sdir`` into the collection ``root`` (atomically: a staging folder moved in), with
    one ``meta/sata.json`` whose episode list follows the merged dataset's order, then removes the shards."""
    _merge(_shard_roots(sdir), root, episodes)
    shutil.rmtree(sdir)


def merge_collections(roots: list[Path], out: Path) -> Path:
    """One collection ``out`` holding every episode of the collections ``roots`` (in that order), e.g. 200
    demonstrations and 400 more recorded later from other seeds. They must be the same collection but for their
    seeds (task, expert, features, env and task config); seeds used by two of them are refused. The sources are
    read, not changed."""
    from sata.data.collect import CollectionMismatchError, _identity, verify_collection

    roots = [Path(r) for r in roots]
    if len(roots) < 2:
        raise ValueError(f"give at least two collections to merge, got {len(roots)}")
    if out.exists():
        raise CollectionMismatchError(f"{out} exists; merge into a new folder")
    states = [load_collection_metadata(r) for r in roots]
    for r, st in zip(roots, states, strict=True):
        verify_collection(r, st)
    first = {k: v for k, v in _identity(states[0]).items() if k != "seed_start"}
    for r, st in zip(roots[1:], states[1:], strict=True):
        other = {k: v for k, v in _identity(st).items() if k != "seed_start"}
        diffs = sorted(k for k in first if first[k] != other.get(k))
        if diffs:
            raise CollectionMismatchError(f"{r} is not the same collection as {roots[0]}: {', '.join(diffs)} differ")
    seen: dict[int, Path] = {}
    for r, st in zip(roots, states, strict=True):
        for s in st["collection_seeds"]:
            if s in seen:
                raise CollectionMismatchError(f"seed {s} was used by both {seen[s]} and {r}; merged demonstrations "
                                              "must come from distinct seeds")  # fmt: skip
            seen[s] = r
    _merge(roots, out, sum(len(st["episodes"]) for st in states), merged_from=[str(r) for r in roots])
    return out


def _fix_episode_file_indices(root: Path) -> bool:
    """Sets every ``meta/episodes`` row's own ``meta/episodes/chunk_index`` / ``file_index`` to the file it is
    in. LeRobot 0.6.1's ``aggregate_datasets`` adds the destination's file offset to each source row's index but
    appends the rows into one file, so a merged dataset's rows name files that do not exist: LeRobot reads it
    (it globs the files), but merging it again fails. Returns whether anything changed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    changed = False
    for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        chunk, file = int(path.parent.name.split("-")[1]), int(path.stem.split("-")[1])
        table = pq.read_table(path)
        wrong = False
        for name, value in (("meta/episodes/chunk_index", chunk), ("meta/episodes/file_index", file)):
            i = table.column_names.index(name)
            if set(table.column(i).to_pylist()) != {value}:
                table = table.set_column(i, name, pa.array([value] * table.num_rows, type=table.schema.field(i).type))
                wrong = True
        changed |= wrong
        if wrong:
            tmp = path.with_name(f".{path.name}.fix")
            pq.write_table(table, tmp)
            os.replace(tmp, path)
    return changed


def _consistent_view(root: Path, view: Path) -> Path:
    """``root`` itself, or, where its episode rows name wrong files (merged by an earlier version), a folder of
    links to its data with a corrected copy of ``meta/``: the source is read, never changed."""
    import pyarrow.parquet as pq

    for path in (root / "meta" / "episodes").glob("chunk-*/file-*.parquet"):
        want = {int(path.stem.split("-")[1])}
        if set(pq.read_table(path, columns=["meta/episodes/file_index"]).column(0).to_pylist()) != want:
            break
    else:
        return root
    view.mkdir(parents=True)
    for entry in root.iterdir():
        if entry.name != "meta":
            (view / entry.name).symlink_to(entry.resolve())
    shutil.copytree(root / "meta", view / "meta")
    _fix_episode_file_indices(view)
    return view


def _merge(shards: list[Path], root: Path, episodes: int, merged_from: list[str] | None = None) -> None:
    from lerobot.datasets.aggregate import aggregate_datasets

    states = [load_collection_metadata(p) for p in shards]
    staging = staging_dir(root, "merging")
    if staging.exists():
        shutil.rmtree(staging)
    used = [(p, st) for p, st in zip(shards, states, strict=True) if st["episodes"]]
    repo_id = states[0]["repo_id"]
    # concatenate_data=False: every shard file is copied as a file of its own. Packing them into larger files
    # (LeRobot's default) rereads and rewrites the growing file at every append: 200 usb_mate episodes
    # (13 images a frame) were still merging after 10 minutes.
    views = staging.with_name(staging.name + "-sources")
    try:
        roots = [_consistent_view(p, views / str(k)) for k, (p, _) in enumerate(used)]
        aggregate_datasets([repo_id] * len(used), repo_id, roots=roots, aggr_root=staging,
                           concatenate_data=False)  # fmt: skip
    finally:
        shutil.rmtree(views, ignore_errors=True)
    _fix_episode_file_indices(staging)
    merged_eps: list[dict] = []
    for _, st in used:
        merged_eps.extend({**e, "episode_index": len(merged_eps)} for e in st["episodes"])
    failed = sorted((f for st in states for f in st["failed"]), key=lambda f: f["seed"])
    state = {
        **{k: v for k, v in states[0].items() if k not in ("episodes", "failed", "collection_seeds", "commit")},
        "created_at": min(st["created_at"] for st in states),
        "target_episodes": int(episodes),
        "episodes": merged_eps,
        "failed": failed,
        "collection_seeds": sorted(s for st in states for s in st["collection_seeds"]),
        "workers": len(shards),  # how many shards were merged (episode order: shard by shard)
        "commit": {"id": 0, "files": [], "snapshot": []},
    }
    if merged_from is not None:
        state["seed_start"] = min(st["seed_start"] for st in states)
        state["merged_from"] = [{"root": r, "seed_start": st["seed_start"], "episodes": len(st["episodes"])}
                                for r, st in zip(merged_from, states, strict=True)]  # fmt: skip
        state.pop("workers")
    _write_commit(staging, state)
    publish(staging, root)
