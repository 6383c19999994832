"""Recording the scripted expert into a LeRobot v3 dataset (the paper's demonstrations, "Data Collection").

``collect`` rolls a task's expert for successive collection seeds (``sata.data.seeds``) and records every
successful episode; failed ones are counted and listed, not recorded. The dataset carries what a policy needs
to anchor its tactile tokens in ``meta/sata.json``: the env's ``dataset_metadata()`` (URDF text, joint names,
base link, tactile key -> sensor link, task config) plus the seeds, the failures and the expert.

Durability. LeRobot 0.6.1 keeps a dataset's data parquet open until ``finalize()`` (no footer before it) and
rewrites ``meta/info.json`` after every ``save_episode``, so an interrupted, un-finalized dataset cannot be
read back. Here every episode (``commit_every`` episodes) is one writer session: ``LeRobotDataset.resume``,
record, ``finalize``; a resumed writer always starts new data/episode/video files, so files of earlier sessions
are never written again. After each session a *commit* is written atomically to ``meta/sata.json``: the list
of the dataset's files and a copy of the three files LeRobot rewrites (``info.json``, ``stats.json``,
``tasks.parquet``). Opening an existing collection rolls the directory back to its last commit (deletes files
it does not list, restores the three copies), so a run killed anywhere, even inside LeRobot's writes, resumes
from its last finished episode with the same seeds.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sata.data.dart import DartExpert, DartNoise
from sata.data.seeds import collection_seeds
from sata.utils.io import atomic_write_json, sha256_file

SATA_META = "meta/sata.json"
"""The collection's metadata and commit record, relative to the dataset root."""
COMMIT_DIR = "meta/sata_commit"
FORMAT = "sata-collection/1"
_REWRITTEN = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")  # LeRobot rewrites these in place
_TRACKED = ("data", "videos", "meta/episodes", "images")  # LeRobot adds files here (images/: temporary PNGs)
_IMAGE_NAMES = ["height", "width", "channel"]

EnvFactory = Callable[[str], Any]


class CollectionMismatchError(ValueError):
    """The output directory holds a different collection (task, config, expert or features)."""


class CollectionDamagedError(ValueError):
    """A collection's committed files are missing, truncated or corrupt: resuming over them would report
    episodes that LeRobot cannot read."""


# ------------------------------------------------------------------------------------------------
# tasks and envs


def known_tasks() -> tuple[str, ...]:
    from sata import envs  # the task package; imported lazily so that recording code imports without it

    return tuple(envs.TASKS)


def check_task(task: str) -> str:
    """``task``, or a ValueError that lists the known tasks."""
    tasks = known_tasks()
    if task not in tasks:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(tasks)}")
    return task


def default_env_factory(task: str):
    from sata import envs

    return envs.make(check_task(task))


def rollout(
    env, expert, seed: int, on_step: Callable[[dict, np.ndarray], None] | None = None
) -> tuple[dict, int, dict]:
    """One expert episode from ``env.reset(seed=seed)``; ``on_step(obs, action)`` sees every (observation, the
    action taken from it) pair. Returns the last step's info, the number of steps and the last observation.
    An ``expert`` with ``execute(obs, action)`` (DAgger, ``sata.data.dagger``) records ``action`` as its label
    and runs what ``execute`` returns."""
    obs, _ = env.reset(seed=seed)
    expert.reset()
    execute = getattr(expert, "execute", None)
    steps = 0
    while True:
        action = np.asarray(expert.act(obs), dtype=np.float32)
        if on_step is not None:
            on_step(obs, action)
        obs, _, terminated, truncated, info = env.step(action if execute is None else execute(obs, action))
        steps += 1
        if terminated or truncated:
            return dict(info), steps, obs


def _expert_kind(u, blind: bool, expert: str | None) -> str:
    """The expert kind to record with; an unknown kind lists the task's experts."""
    if hasattr(u, "expert_kind"):
        return u.expert_kind(blind, expert)
    kind = expert or ("blind" if blind else "privileged")
    if kind not in ("privileged", "blind"):
        raise ValueError(f"this environment has no {kind!r} expert; its experts: privileged, blind")
    return kind


def features_from_env(env, camera_video: bool = False) -> dict[str, dict]:
    """LeRobot features of ``env``'s observation and action spaces: ``observation.state`` and ``action`` as
    float32 with the joint names, cameras as ``image`` (``video`` with ``camera_video``), tactile images always
    as lossless ``image``."""
    from gymnasium import spaces

    u = env.unwrapped
    joints = list(u.dataset_metadata()["joint_names"])
    features: dict[str, dict] = {}
    for key, space in u.observation_space.spaces.items():
        if not isinstance(space, spaces.Box):
            raise TypeError(f"observation {key!r}: only Box spaces can be recorded, got {type(space).__name__}")
        shape = tuple(int(s) for s in space.shape)
        if key.startswith("observation.images."):
            if space.dtype != np.uint8 or len(shape) != 3 or shape[2] != 3:
                raise TypeError(f"observation {key!r}: expected a uint8 (H, W, 3) image, got {space.dtype} {shape}")
            tactile = key.startswith("observation.images.tactile_")
            dtype = "video" if camera_video and not tactile else "image"
            features[key] = {"dtype": dtype, "shape": shape, "names": list(_IMAGE_NAMES)}
        else:
            names = joints if key == "observation.state" and shape == (len(joints),) else None
            features[key] = {"dtype": "float32", "shape": shape, "names": names}
    act = u.action_space
    if tuple(act.shape) != (len(joints),):
        raise TypeError(f"action space {tuple(act.shape)} does not match the {len(joints)} joint names")
    features["action"] = {"dtype": "float32", "shape": tuple(int(s) for s in act.shape), "names": joints}
    return features


def _frame(obs: dict, action: np.ndarray, features: dict, task: str) -> dict:
    frame: dict[str, Any] = {"task": task}
    for key, ft in features.items():
        value = action if key == "action" else obs[key]
        # A copy: LeRobot keeps non-image values by reference until save_episode, and an env may reuse buffers.
        frame[key] = np.array(value, dtype=np.uint8 if ft["dtype"] in ("image", "video") else np.float32)
    return frame


# ------------------------------------------------------------------------------------------------
# the commit record


def _jsonable(obj):
    return json.loads(json.dumps(obj, default=list))


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _finite_or_none(x) -> float | None:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _tracked_files(root: Path) -> list[str]:
    out = []
    for d in _TRACKED:
        base = root / d
        if base.is_dir():
            out.extend(p.relative_to(root).as_posix() for p in base.rglob("*") if p.is_file())
    return sorted(out)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_commit(root: Path, state: dict) -> None:
    """Snapshots the rewritten files, then publishes ``state`` with the new commit atomically."""
    cid = state["commit"]["id"] + 1
    snap = root / COMMIT_DIR / f"{cid:06d}"
    if snap.exists():  # left by a run killed before it published this commit
        shutil.rmtree(snap)
    snap.mkdir(parents=True)
    saved = []
    for rel in _REWRITTEN:
        if (root / rel).exists():
            shutil.copyfile(root / rel, snap / Path(rel).name)
            _fsync(snap / Path(rel).name)
            saved.append(rel)
    files = _tracked_files(root)
    # Every file's SHA-256, so that resume can check the bytes of every commit, not only the last: a file the
    # previous commit hashed and that has kept its size and mtime since keeps its hash (hashing the whole
    # dataset at every commit would cost O(episodes^2)); anything new or touched is fsynced and hashed.
    before = state["commit"]
    old_hashes, old_sizes, old_mtimes = (before.get(k, {}) for k in ("sha256", "sizes", "mtimes_ns"))
    stats = {rel: (root / rel).stat() for rel in files}
    hashes = {}
    for rel in files:
        st = stats[rel]
        if rel in old_hashes and old_sizes.get(rel) == st.st_size and old_mtimes.get(rel) == st.st_mtime_ns:
            hashes[rel] = old_hashes[rel]
        else:
            _fsync(root / rel)
            hashes[rel] = sha256_file(root / rel)
    sizes = {rel: st.st_size for rel, st in stats.items()}
    mtimes = {rel: st.st_mtime_ns for rel, st in stats.items()}
    state["commit"] = {"id": cid, "files": files, "snapshot": saved, "sizes": sizes, "sha256": hashes,
                       "mtimes_ns": mtimes}  # fmt: skip
    state["updated_at"] = _now()
    atomic_write_json(root / SATA_META, state)
    for old in (root / COMMIT_DIR).iterdir():
        if old.name != snap.name:
            shutil.rmtree(old, ignore_errors=True)


def _recover(root: Path, state: dict) -> None:
    """Rolls ``root`` back to the last commit in ``state``."""
    commit = state["commit"]
    listed = set(commit["files"])
    present = set(_tracked_files(root))
    missing = sorted(listed - present)
    if missing:
        listed_missing = ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else "")
        raise CollectionDamagedError(f"{root}: {len(missing)} file(s) of the last commit are missing "
                                     f"({listed_missing}); {_DAMAGED_HINT}")  # fmt: skip
    for rel in sorted(present - listed):
        (root / rel).unlink()
    for d in _TRACKED:  # empty folders left by the removed files
        base = root / d
        if base.is_dir():
            for sub in sorted((p for p in base.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
                if not any(sub.iterdir()):
                    sub.rmdir()
    snap = root / COMMIT_DIR / f"{commit['id']:06d}"
    for rel in _REWRITTEN:
        target = root / rel
        if rel in commit["snapshot"]:
            src = snap / Path(rel).name
            if not target.exists() or target.read_bytes() != src.read_bytes():
                tmp = target.with_name(f".{target.name}.restore")
                shutil.copyfile(src, tmp)
                os.replace(tmp, target)
        elif target.exists():
            target.unlink()
    if (root / COMMIT_DIR).is_dir():
        for old in (root / COMMIT_DIR).iterdir():
            if old.name != snap.name:
                shutil.rmtree(old, ignore_errors=True)


_DAMAGED_HINT = ("the collection cannot resume over it (LeRobot could not read it either): restore the folder from a "
                 "copy, or record into a new --out")  # fmt: skip


def _parquet_rows(path: Path) -> int:
    """Rows of a parquet file, read from its footer (a truncated or overwritten file has none)."""
    import pyarrow.parquet as pq

    return pq.read_metadata(path).num_rows


def verify_collection(root: Path, state: dict) -> None:
    """Checks that the files the last commit lists are the ones it wrote, before anything is recorded over
    them: sizes and bytes (SHA-256) of every file (commits of versions before 2026-12-18 hashed only the files
    they added: those are checked by size alone), every parquet's footer, and the
    episode index (meta/episodes and info.json against the commit's episodes). Raises CollectionDamagedError
    naming the first damaged file."""
    commit = state["commit"]
    sizes, hashes = commit.get("sizes", {}), commit.get("sha256", {})  # absent in commits of older versions

    def damaged(rel: str, why: str) -> CollectionDamagedError:
        return CollectionDamagedError(f"{root / rel}: {why}; {_DAMAGED_HINT}")

    for rel in commit["files"]:
        size = (root / rel).stat().st_size
        if rel in sizes and size != sizes[rel]:
            raise damaged(rel, f"{size} bytes, the last commit wrote {sizes[rel]} (truncated or changed)")
        if rel in hashes and sha256_file(root / rel) != hashes[rel]:
            raise damaged(rel, "its bytes differ from those the last commit wrote (corrupted)")
    rows = {"data": 0, "meta/episodes": 0}
    for rel in [*commit["files"], *commit["snapshot"]]:  # (the snapshot: tasks.parquet once an episode is in)
        if rel.endswith(".parquet"):
            try:
                n = _parquet_rows(root / rel)
            except Exception as e:  # pyarrow's ArrowInvalid, OSError
                raise damaged(rel, f"not a readable parquet file ({str(e).splitlines()[0]})") from None
            for top in rows:
                if rel.startswith(top + "/"):
                    rows[top] += n
    try:
        info = json.loads((root / "meta/info.json").read_text())
        info_eps, info_frames = int(info["total_episodes"]), int(info["total_frames"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise damaged("meta/info.json", f"not LeRobot's dataset info ({type(e).__name__}: {e})") from None
    episodes = len(state["episodes"])
    frames = sum(int(e["frames"]) for e in state["episodes"])
    for rel, have, want in (("meta/episodes", rows["meta/episodes"], episodes),
                            ("meta/info.json", info_eps, episodes)):  # fmt: skip
        if have != want:
            raise damaged(rel, f"lists {have} episodes, the last commit recorded {want}")
    for rel, have in (("data", rows["data"]), ("meta/info.json", info_frames)):
        if have != frames:
            raise damaged(rel, f"holds {have} frames, the last commit recorded {frames}")


def _identity(state: dict) -> dict:
    return {k: state[k] for k in ("task", "task_description", "fps", "expert", "seed_start", "features", "env")}


def _config_defaults_filled(ident: dict) -> dict:
    """``ident`` with its recorded task config read back through the task's config class, so that a field added
    after the recording (e.g. card_slide's ``press_point_m``) reads as its default, which is what the recording
    ran with. Applied to both sides of a resume's comparison; a config the class cannot read (a field this version
    does not know) is left as it is, for the mismatch to name."""
    env = ident.get("env")
    if not (isinstance(env, dict) and isinstance(env.get("task_config"), dict)):
        return ident
    try:
        from sata.envs import task_class

        config = task_class(ident["task"]).config_class.from_json_dict(env["task_config"])
    except (ImportError, ValueError, TypeError):  # (ImportError: the tests' stand-in sata.envs has no task_class)
        return ident
    return {**ident, "env": {**env, "task_config": config.to_json_dict()}}


def _check_same(root: Path, have: dict, want: dict) -> None:
    diffs = []
    for key, value in want.items():
        if have.get(key) != value:
            if isinstance(value, dict) and isinstance(have.get(key), dict):
                sub = sorted(k for k in set(value) | set(have[key]) if value.get(k) != have[key].get(k))
                fields = []
                for k in sub:  # the task's config: name each field with both values (a resume with another --env)
                    old, new = have[key].get(k), value.get(k)
                    if isinstance(old, dict) and isinstance(new, dict) and k == "task_config":
                        fields += [f"{k}.{f} (recorded {old.get(f)!r}, requested {new.get(f)!r})"
                                   for f in sorted(set(old) | set(new)) if old.get(f) != new.get(f)]  # fmt: skip
                    else:
                        fields.append(k)
                diffs.append(f"{key} ({', '.join(fields)})")
            else:
                diffs.append(f"{key} (recorded {have.get(key)!r}, requested {value!r})")
    if diffs:
        raise CollectionMismatchError(
            f"{root} holds a different collection; these differ: {'; '.join(diffs)}. "
            "Use another --out directory (or delete this one) to record this configuration."
        )


def load_collection_metadata(root: str | Path) -> dict:
    """The ``meta/sata.json`` of a collection (a CollectionDamagedError naming it when it is not JSON)."""
    path = Path(root) / SATA_META
    try:
        return json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:  # written atomically, so only damage from outside does this
        raise CollectionDamagedError(
            f"{path}: not a collection record ({e}); restore it from a copy (the LeRobot "
            "dataset beside it may be intact), or record into a new --out"
        ) from None


# ------------------------------------------------------------------------------------------------
# collect


_INCOMING = ".sata-incoming"
"""Prefix of the staging folder of a new collection built inside an existing, empty ``root``."""
_LEROBOT_ENTRIES = ("meta", "data", "videos", "images")


def staging_dir(root: Path, tag: str) -> Path:
    """Where a new collection for ``root`` is built before ``publish`` moves it there: beside ``root`` when it does
    not exist (one rename then publishes it), inside it when it does. An existing ``root`` can be a mount point
    (a Docker volume) or a symlink: neither can be removed or renamed over, and its parent may lie on another
    filesystem, so ``root`` itself stays and only its contents move."""
    if root.is_symlink() and not root.exists():
        raise CollectionMismatchError(f"{root} is a symlink to {os.readlink(root)}, which does not exist")
    if root.is_dir():
        return root / f"{_INCOMING}-{tag}"
    return root.with_name(f".{root.name}.{tag}")


def publish(staging: Path, root: Path) -> None:
    """Moves the finished collection ``staging`` (from ``staging_dir``) to ``root``. Into an existing folder the
    entries move one by one (renames within one filesystem) and ``meta/sata.json`` comes last: until it is there
    the folder is no collection, and the next run clears what came in (``clear_stale``)."""
    if staging.parent != root:
        os.replace(staging, root)
        return
    pending = staging / "sata.json.pending"
    os.replace(staging / SATA_META, pending)
    for entry in sorted(staging.iterdir()):
        if entry != pending:
            os.replace(entry, root / entry.name)
    os.replace(pending, root / SATA_META)
    staging.rmdir()


def clear_stale(root: Path) -> None:
    """Removes what an interrupted creation left: the staging folder beside ``root``, or, inside an existing
    ``root`` that holds no collection yet, the staging folder and the LeRobot entries it had moved in (``root``
    was empty when the creation began; anything else in it stays, and the folder is then refused)."""
    if root.parent.is_dir():
        for stale in root.parent.glob(f".{root.name}.creating-*"):
            shutil.rmtree(stale, ignore_errors=True)
    if not root.is_dir():
        return
    incoming = list(root.glob(f"{_INCOMING}-*"))
    if incoming and not (root / SATA_META).exists():
        for name in _LEROBOT_ENTRIES:
            if (root / name).is_dir():
                shutil.rmtree(root / name)
    for stale in incoming:
        shutil.rmtree(stale, ignore_errors=True)


def _create(root: Path, repo_id: str, state: dict, features: dict, fps: int, camera_video: bool) -> None:
    """Creates the empty dataset and its first commit in a staging folder, then moves it to ``root``."""
    from lerobot.datasets import LeRobotDataset

    staging = staging_dir(root, f"creating-{os.getpid()}")
    if staging.exists():
        shutil.rmtree(staging)
    ds = LeRobotDataset.create(
        repo_id=repo_id, fps=fps, features=features, root=staging, robot_type="sata_hand", use_videos=camera_video
    )
    ds.finalize()
    _write_commit(staging, state)
    publish(staging, root)


def open_collection(root: Path, want: dict, repo_id: str, features: dict, camera_video: bool) -> dict:
    """The state of the collection at ``root``: an existing one (checked to be the collection ``want``
    describes, then rolled back to its last commit) or a new, empty one. Refuses a folder that holds anything
    else."""
    import lerobot

    import sata

    clear_stale(root)
    if (root / SATA_META).exists():
        state = load_collection_metadata(root)
        if state.get("format") != FORMAT:
            raise CollectionMismatchError(f"{root / SATA_META}: unknown format {state.get('format')!r}")
        if state.get("merged_from"):
            raise CollectionMismatchError(f"{root} was merged from {len(state['merged_from'])} collections "
                                          "(`sata merge`); it is not resumed: record into a new --out and merge "
                                          "again")  # fmt: skip
        _check_same(root, _config_defaults_filled(_identity(state)), _config_defaults_filled(want))
        _recover(root, state)
        verify_collection(root, state)
    elif root.exists() and (not root.is_dir() or any(root.iterdir())):
        what = "a LeRobot dataset not recorded by `sata collect`" if (root / "meta/info.json").exists() else (
            "not an empty folder")  # fmt: skip
        raise CollectionMismatchError(f"{root} is {what} (no {SATA_META}); refusing to write into it")
    else:
        state = {
            "format": FORMAT,
            **want,
            "repo_id": repo_id,
            "sata_version": sata.__version__,
            "lerobot_version": getattr(lerobot, "__version__", None),
            "created_at": _now(),
            "updated_at": None,
            "target_episodes": 0,  # set by the caller
            "episodes": [],  # recorded: episode_index, seed, frames, ...
            "failed": [],  # not recorded: seed, end_event
            "collection_seeds": [],  # every seed used, in order
            "commit": {"id": 0, "files": [], "snapshot": []},
        }
        _create(root, repo_id, state, features, want["fps"], camera_video)
        state = load_collection_metadata(root)
    return state


def collect(
    task: str,
    episodes: int,
    out_dir: str | Path,
    *,
    env_factory: EnvFactory | None = None,
    blind: bool = False,
    repo_id: str | None = None,
    seed_start: int = 0,
    camera_video: bool = False,
    progress: bool = True,
    commit_every: int = 1,
    env_overrides: dict | None = None,
    expert: str | None = None,
    workers: int = 1,
    dart: DartNoise | None = None,
) -> Path:
    """Records ``episodes`` successful expert episodes of ``task`` into a LeRobot v3 dataset at ``out_dir``.

    Seeds are the collection seeds ``seed_start, seed_start + 1, ...`` in order; failed episodes use up their
    seed and are listed in ``meta/sata.json``. Rerunning the same call after an interruption continues with the
    next unused seed and stops at exactly ``episodes`` recorded episodes. ``commit_every`` episodes make one
    LeRobot writer session (fewer, larger files; a hard kill loses at most that many). ``env_overrides``
    replace fields of the task's config (``sata.envs.make(task, **env_overrides)``, e.g. the arm's
    ``base_pos_m``, or ``privileged_state``); they are part of the recorded env metadata, so a folder recorded
    with other overrides is refused. ``expert`` names the task's expert kind (``privileged``, the default;
    ``blind``; ``observed``: acting only on what the policy observes); it is recorded in ``meta/sata.json``.
    ``workers`` > 1 runs the episodes in that many processes, each recording into its own shard, then merges
    the shards (``sata.data.collect_parallel``): the same episodes (seeds) as one process records.
    ``dart`` (``sata.data.dart.DartNoise``) runs the expert's actions with arm noise and records its clean
    actions (recorded in ``meta/sata.json`` as ``expert.dart``). Returns ``out_dir``."""
    if episodes < 0 or commit_every < 1 or workers < 1:
        raise ValueError(f"need episodes >= 0, commit_every >= 1 and workers >= 1, got {episodes}, {commit_every}, "
                         f"{workers}")  # fmt: skip
    collection_seeds(1, start=seed_start)  # a start outside the collection range fails here
    root = Path(out_dir)
    asked_repo_id, repo_id = repo_id, repo_id or f"local/sata_{task}"
    if env_overrides and env_factory is not None:
        raise ValueError("give env_factory or env_overrides, not both")
    if env_overrides:
        from sata import envs

        env = envs.make(check_task(task), **env_overrides)
    else:
        env = (env_factory or default_env_factory)(task)
    try:
        u = env.unwrapped
        kind = _expert_kind(u, blind, expert)
        features = features_from_env(env, camera_video)
        # Datasets of the privileged and blind experts keep the record of earlier versions (they resume).
        expert_record = {"kind": "scripted", "blind": kind == "blind"}
        if kind not in ("privileged", "blind"):
            expert_record["expert"] = kind
        if dart is not None:
            expert_record["dart"] = dart.to_json()
            make_expert_of(env, kind, expert_record["dart"])  # an expert that cannot take the noise fails here
        want = {
            "task": task,
            "task_description": str(u.task_description),
            "fps": int(u.fps),
            "expert": expert_record,
            "seed_start": int(seed_start),
            "features": _jsonable(features),
            "env": _jsonable(u.dataset_metadata()),
        }
        from sata.data.collect_parallel import shards_dir

        with collection_lock(root):
            clear_stale(root)
            if (root / SATA_META).exists() and shards_dir(root).exists():
                shutil.rmtree(shards_dir(root))  # left by a parallel collection killed after its merge
            if asked_repo_id and (root / SATA_META).exists():
                recorded = load_collection_metadata(root).get("repo_id")
                if recorded != asked_repo_id:
                    raise CollectionMismatchError(f"{root} was recorded with --repo-id {recorded!r}, not "
                                                  f"{asked_repo_id!r}; resume it without --repo-id (or with that "
                                                  "one), or record into a new --out")  # fmt: skip
            if workers > 1 and not (root / SATA_META).exists():  # an existing collection continues in one process
                from sata.data.collect_parallel import collect_parallel

                return collect_parallel(task, episodes, root, want=want, repo_id=repo_id, features=features,
                                        camera_video=camera_video, kind=kind, workers=workers, progress=progress,
                                        env_factory=env_factory, env_overrides=env_overrides,
                                        commit_every=commit_every)  # fmt: skip
            state = open_collection(root, want, repo_id, features, camera_video)
            if len(state["episodes"]) > episodes:
                raise ValueError(f"{root} already holds {len(state['episodes'])} episodes, more than {episodes} "
                                 "asked for")  # fmt: skip
            state["target_episodes"] = int(episodes)
            _record(env, state, root, episodes, features, kind, progress, commit_every)
    finally:
        env.close()
    return root


class CollectionBusyError(ValueError):
    """Another process is recording into the same folder."""


@contextlib.contextmanager
def collection_lock(root: Path):
    """Holds an exclusive ``flock`` on the folder ``root`` itself (created when missing, removed again if it is
    still empty at the end) while a collection writes into it: a second collector on the same folder is
    refused at once. The lock goes with the process, so a killed run never leaves it behind."""
    import fcntl

    created = not root.exists()
    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CollectionBusyError(f"{root}: another `sata collect` is recording into this folder; wait for it "
                                      "to finish (rerunning then resumes), or use another --out") from None  # fmt: skip
        yield
    finally:
        os.close(fd)  # releases the lock
        if created and root.is_dir() and not any(root.iterdir()):
            root.rmdir()


class SequentialSeeds:
    """The seed source of a one-process collection: the next unused collection seed, until ``episodes``
    episodes are recorded; every success is recorded, every failure listed."""

    def __init__(self, episodes: int):
        self.episodes = episodes

    def next_seed(self, state: dict, new_eps: list, new_failed: list) -> int | None:
        if len(state["episodes"]) + len(new_eps) >= self.episodes:
            return None
        (seed,) = collection_seeds(1, start=state["seed_start"] + len(state["collection_seeds"]) + len(new_eps)
                                   + len(new_failed))  # fmt: skip
        return seed

    def decide(self, seed: int, info: dict) -> str:
        """``save`` (record the episode), ``fail`` (list it as failed) or ``drop`` (as if never run)."""
        return "save" if bool(info.get("is_success", False)) else "fail"


def make_expert_of(env, kind: str, dart: dict | None = None):
    """The task's expert of ``kind``; with ``dart`` (``DartNoise`` fields, as recorded in ``meta/sata.json``) it
    runs its actions with arm noise and records the clean ones (``sata.data.dart``)."""
    u = env.unwrapped
    expert = u.make_expert(kind=kind) if kind not in ("privileged", "blind") else u.make_expert(blind=kind == "blind")
    if dart:
        expert = DartExpert(env, expert, DartNoise.from_json(dart))
    return expert


def _record(env, state, root, episodes, features, kind, progress, commit_every) -> None:
    from tqdm import tqdm

    expert = make_expert_of(env, kind, state["expert"].get("dart"))
    bar = tqdm(total=episodes, initial=len(state["episodes"]), desc=state["task"], unit="ep", disable=not progress)

    def postfix():
        tried = len(state["collection_seeds"])
        bar.set_postfix(success=f"{len(state['episodes'])}/{tried}", failed=len(state["failed"]))

    postfix()
    try:
        record_sessions(env, expert, state, root, features, commit_every, SequentialSeeds(episodes),
                        lambda n: (bar.update(n), postfix()))  # fmt: skip
    finally:
        bar.close()


def record_sessions(env, expert, state, root, features, commit_every, source, on_commit=None) -> None:
    """Writer sessions of up to ``commit_every`` episodes each, on the seeds ``source`` gives (``next_seed``,
    None when done) and recorded as it ``decide``s, until the source is exhausted. ``on_commit(n)`` after each
    session with the number of episodes it recorded."""
    from lerobot.datasets import LeRobotDataset

    while True:
        seed = source.next_seed(state, [], [])
        if seed is None:
            return
        ds = LeRobotDataset.resume(state["repo_id"], root=root)
        new_eps, exhausted = _session(ds, env, expert, state, root, features, commit_every, source, seed)
        if on_commit is not None:
            on_commit(len(new_eps))
        if exhausted:
            return


def _session(ds, env, expert, state, root, features, commit_every, source, seed) -> tuple[list[dict], bool]:
    """Up to ``commit_every`` expert episodes into the writer ``ds``, from ``seed`` on (then ``source``'s next
    seeds), then finalize and commit. Returns the episodes it recorded and whether the source is exhausted. On an
    interruption it commits the finished ones (or, if LeRobot itself was cut off, rolls back to the last commit)
    and re-raises."""
    new_eps: list[dict] = []
    new_failed: list[dict] = []
    dropped = 0
    saving = ok = exhausted = False

    def add(obs, action):
        ds.add_frame(_frame(obs, action, features, state["task_description"]))

    try:
        while True:
            info, steps, _ = rollout(env, expert, seed, add)
            verdict = source.decide(seed, info)
            if verdict == "save":
                saving = True
                ds.save_episode()
                saving = False
                new_eps.append({
                    "episode_index": len(state["episodes"]) + len(new_eps),
                    "seed": seed,
                    "frames": steps,
                    "completion_time_s": _finite_or_none(info.get("completion_time_s")),
                    "first_contact_success": bool(info.get("first_contact_success", False)),
                    "end_event": info.get("end_event"),
                    **(source.annotate(seed, info) if hasattr(source, "annotate") else {}),
                })  # fmt: skip
            else:
                ds.clear_episode_buffer()
                if verdict == "fail":
                    new_failed.append({"seed": seed, "end_event": info.get("end_event")})
                else:  # a seed past the collection's end (a parallel collection ran it ahead): as if never run
                    dropped += 1
            if len(new_eps) + len(new_failed) + dropped >= commit_every:
                break
            seed = source.next_seed(state, new_eps, new_failed)
            if seed is None:
                exhausted = True
                break
        ok = True
    finally:
        # Cut off: drop the unfinished episode's frames (inside save_episode LeRobot has already consumed part of
        # its buffer, so it is only discarded), keep the episodes this session finished. A failure here (a full
        # disk in finalize) must neither hide the interruption nor skip the rollback.
        cleanup_error: BaseException | None = None
        try:
            if saving or ds.has_pending_frames():
                ds.clear_episode_buffer(delete_images=not saving)
            ds.finalize()
        except Exception as e:
            cleanup_error = e
        expected = len(state["episodes"]) + len(new_eps)
        if cleanup_error is None and not saving and ds.meta.total_episodes == expected:
            state["episodes"].extend(new_eps)
            state["failed"].extend(new_failed)
            used = sorted([e["seed"] for e in new_eps] + [f["seed"] for f in new_failed])
            state["collection_seeds"] = [*state["collection_seeds"], *used]
            _write_commit(root, state)
        else:  # the interruption hit LeRobot's own writes: back to the last commit
            _recover(root, load_collection_metadata(root))
            state.update(load_collection_metadata(root))
            if ok:
                if cleanup_error is not None:
                    raise cleanup_error
                raise RuntimeError(f"{root}: LeRobot holds {ds.meta.total_episodes} episodes, expected {expected}")
    return new_eps, exhausted
