"""Recording the expert into LeRobot v3 datasets (sata.data.collect), against the fake env of tests/fake_env.py:
round trip, resume after an interruption, failed episodes, refusal of a different collection, seed ranges."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from fake_env import CAM, FINGERS, JOINTS, TACTILE, expected_action, expected_obs, factory

from sata.data import SeedRangeError, collection_seeds, evaluation_seeds, seed_kind
from sata.data.collect import SATA_META, CollectionMismatchError, collect, load_collection_metadata

REPO = "local/fake"


def load(root):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(REPO, root=root)


def frames_by_episode(ds):
    out = {}
    for i in range(len(ds)):
        item = ds[i]
        out.setdefault(int(item["episode_index"]), []).append(item)
    return out


def assert_episode_matches(frames, seed, blind=False):
    for t, item in enumerate(frames):
        obs = expected_obs(seed, t)
        assert int(item["frame_index"]) == t
        np.testing.assert_array_equal(item["observation.state"].numpy(), obs["observation.state"])
        np.testing.assert_array_equal(item["action"].numpy(), expected_action(seed, t, blind))
        for key, value in obs.items():
            if key.startswith("observation.images."):  # read back (C, H, W) float in [0, 1]; PNG is lossless
                got = (item[key].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
                np.testing.assert_array_equal(got, value, err_msg=key)


def test_collect_round_trip(tmp_path):
    root = tmp_path / "ds"
    out = collect("usb_insert", 3, root, env_factory=factory(steps=5), repo_id=REPO, progress=False)
    assert out == root
    ds = load(root)
    assert ds.num_episodes == 3 and ds.num_frames == 15 and ds.fps == 30
    f = ds.features
    assert f["observation.state"]["shape"] == (4,) and f["observation.state"]["names"] == list(JOINTS)
    assert f["action"]["dtype"] == "float32" and f["action"]["names"] == list(JOINTS)
    for cam in ("head", "wrist"):
        assert f[f"observation.images.{cam}"]["dtype"] == "image" and f[f"observation.images.{cam}"]["shape"] == CAM
    for finger in FINGERS:
        assert f[f"observation.images.tactile_{finger}"] == {
            "dtype": "image", "shape": TACTILE, "names": ["height", "width", "channel"]}  # fmt: skip
    episodes = frames_by_episode(ds)
    for ep, seed in zip(range(3), (0, 1, 2), strict=True):
        assert len(episodes[ep]) == 5
        assert_episode_matches(episodes[ep], seed)
    assert ds[0]["task"] == "do the usb_insert"
    assert ds[0]["observation.state"].dtype.is_floating_point

    meta = load_collection_metadata(root)
    assert meta["task"] == "usb_insert" and meta["task_description"] == "do the usb_insert"
    assert meta["env"]["urdf"] == "<robot name='fake'/>" and meta["env"]["joint_names"] == list(JOINTS)
    assert meta["env"]["tactile_sensors"]["observation.images.tactile_thumb"] == "thumb_tactile"
    assert meta["env"]["task_config"] == {"variant": "default", "steps": 5}
    assert meta["expert"] == {"kind": "scripted", "blind": False}
    assert [e["seed"] for e in meta["episodes"]] == [0, 1, 2] and meta["collection_seeds"] == [0, 1, 2]
    assert [e["episode_index"] for e in meta["episodes"]] == [0, 1, 2]
    assert meta["failed"] == [] and meta["sata_version"] and meta["created_at"] and meta["updated_at"]
    assert meta["episodes"][0]["completion_time_s"] == pytest.approx(5 / 30)
    # LeRobot's own info.json is untouched by sata (it drops unknown keys on load, so nothing of ours goes there).
    info = json.loads((root / "meta/info.json").read_text())
    assert "sata" not in info and info["robot_type"] == "sata_hand"
    assert not [p for p in (root / "images").rglob("*") if p.is_file()]  # LeRobot's temporary PNGs are gone


def test_failed_episodes_are_skipped_and_listed(tmp_path):
    root = tmp_path / "ds"
    collect("usb_insert", 3, root, env_factory=factory(fail_seeds={1, 3}), repo_id=REPO, progress=False)
    meta = load_collection_metadata(root)
    assert [e["seed"] for e in meta["episodes"]] == [0, 2, 4]
    assert meta["failed"] == [{"seed": 1, "end_event": "dropped"}, {"seed": 3, "end_event": "dropped"}]
    assert meta["collection_seeds"] == [0, 1, 2, 3, 4]
    ds = load(root)
    assert ds.num_episodes == 3
    episodes = frames_by_episode(ds)
    assert_episode_matches(episodes[1], seed=2)
    assert_episode_matches(episodes[2], seed=4)


@pytest.mark.parametrize("how", ["keyboard", "crash"])
def test_interrupted_collection_resumes(tmp_path, how):
    root = tmp_path / "ds"
    kwargs = {"interrupt_at": (3, 2)} if how == "keyboard" else {"crash_at": (3, 2)}
    with pytest.raises(KeyboardInterrupt if how == "keyboard" else RuntimeError):
        collect("usb_insert", 5, root, env_factory=factory(fail_seeds={1}, **kwargs), repo_id=REPO, progress=False)
    # Seeds 0, 2 recorded, 1 failed, 3 interrupted at step 2: the dataset is readable and holds two episodes.
    meta = load_collection_metadata(root)
    assert [e["seed"] for e in meta["episodes"]] == [0, 2] and meta["collection_seeds"] == [0, 1, 2]
    before = load(root)
    assert before.num_episodes == 2
    first = before[0]["observation.images.tactile_thumb"].clone()

    env_factory = factory(fail_seeds={1})
    collect("usb_insert", 5, root, env_factory=env_factory, repo_id=REPO, progress=False)
    meta = load_collection_metadata(root)
    assert [e["seed"] for e in meta["episodes"]] == [0, 2, 3, 4, 5]
    assert meta["collection_seeds"] == [0, 1, 2, 3, 4, 5] and [f["seed"] for f in meta["failed"]] == [1]
    ds = load(root)
    assert ds.num_episodes == 5 and ds.num_frames == 25
    assert (ds[0]["observation.images.tactile_thumb"] == first).all()
    episodes = frames_by_episode(ds)
    for ep, seed in enumerate((0, 2, 3, 4, 5)):
        assert_episode_matches(episodes[ep], seed)
    assert [int(i) for i in ds.hf_dataset["index"]] == list(range(25))

    # The same command once more: nothing to do, nothing changes.
    collect("usb_insert", 5, root, env_factory=env_factory, repo_id=REPO, progress=False)
    assert load(root).num_episodes == 5


def test_hard_kill_inside_lerobot_rolls_back_to_last_commit(tmp_path):
    """A run killed after LeRobot wrote part of an episode (here: an extra un-finalized session) is rolled back
    to the last commit, and the rerun ends with the same dataset as an uninterrupted run."""
    from lerobot.datasets import LeRobotDataset

    root = tmp_path / "ds"
    collect("usb_insert", 2, root, env_factory=factory(), repo_id=REPO, progress=False)
    ds = LeRobotDataset.resume(REPO, root=root)  # a writer that never finalizes, as if killed
    for t in range(5):
        frame = {**expected_obs(99, t), "action": expected_action(99, t), "task": "do the usb_insert"}
        ds.add_frame(frame)
    ds.save_episode()
    ds.writer._pq_writer = None  # leave the parquet file without its footer, like a killed process
    ds.meta._pq_writer = None
    assert json.loads((root / "meta/info.json").read_text())["total_episodes"] == 3
    collect("usb_insert", 3, root, env_factory=factory(), repo_id=REPO, progress=False)
    meta = load_collection_metadata(root)
    assert [e["seed"] for e in meta["episodes"]] == [0, 1, 2]
    ds = load(root)
    assert ds.num_episodes == 3
    assert_episode_matches(frames_by_episode(ds)[2], seed=2)


def test_different_collection_is_refused(tmp_path):
    root = tmp_path / "ds"
    collect("usb_insert", 1, root, env_factory=factory(), repo_id=REPO, progress=False)
    with pytest.raises(CollectionMismatchError, match=r"task_config"):
        collect("usb_insert", 2, root, env_factory=factory(variant="other"), repo_id=REPO, progress=False)
    with pytest.raises(CollectionMismatchError, match=r"task \(recorded 'usb_insert', requested 'card_slide'\)"):
        collect("card_slide", 2, root, env_factory=factory(), repo_id=REPO, progress=False)
    with pytest.raises(CollectionMismatchError, match=r"expert"):
        collect("usb_insert", 2, root, env_factory=factory(), blind=True, repo_id=REPO, progress=False)
    with pytest.raises(CollectionMismatchError, match=r"features"):
        collect("usb_insert", 2, root, env_factory=factory(), camera_video=True, repo_id=REPO, progress=False)
    assert load_collection_metadata(root)["commit"]["id"] == 2 and load(root).num_episodes == 1
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    with pytest.raises(CollectionMismatchError, match=r"not an empty folder"):
        collect("usb_insert", 1, other, env_factory=factory(), repo_id=REPO, progress=False)
    with pytest.raises(ValueError, match=r"already holds 1 episodes"):
        collect("usb_insert", 0, root, env_factory=factory(), repo_id=REPO, progress=False)


def test_blind_expert_is_recorded_as_blind(tmp_path):
    root = tmp_path / "ds"
    collect("usb_insert", 1, root, env_factory=factory(steps=3), blind=True, repo_id=REPO, seed_start=7,
            progress=False)  # fmt: skip
    meta = load_collection_metadata(root)
    assert meta["expert"]["blind"] is True and meta["episodes"][0]["seed"] == 7
    assert_episode_matches(frames_by_episode(load(root))[0], seed=7, blind=True)
    assert (root / SATA_META).is_file()


def test_camera_video(tmp_path):
    """Cameras as LeRobot mp4 videos (lossy, so only shapes are checked); tactile images stay exact PNG."""
    root = tmp_path / "ds"
    collect("usb_insert", 2, root, env_factory=factory(cam_shape=(64, 64, 3)), repo_id=REPO, camera_video=True,
            progress=False)  # fmt: skip
    ds = load(root)
    assert sorted(ds.meta.video_keys) == ["observation.images.head", "observation.images.wrist"]
    assert sorted(ds.meta.image_keys) == ["observation.images.tactile_index", "observation.images.tactile_thumb"]
    item = ds[7]  # episode 1 (seed 1), frame 2
    assert item["observation.images.head"].shape == (3, 64, 64)
    got = (item["observation.images.tactile_thumb"].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
    np.testing.assert_array_equal(got, expected_obs(1, 2, (64, 64, 3))["observation.images.tactile_thumb"])


def test_seed_ranges_are_disjoint(tmp_path):
    assert list(collection_seeds(3)) == [0, 1, 2] and list(collection_seeds(2, start=10)) == [10, 11]
    assert evaluation_seeds(2)[0] == 1_000_000 and seed_kind(999_999) == "collection"
    assert seed_kind(evaluation_seeds(1, start=5)[0]) == "evaluation"
    assert list(collection_seeds(1, start=999_999)) == [999_999]
    with pytest.raises(SeedRangeError, match="would leave the collection range"):
        collection_seeds(2, start=999_999)
    with pytest.raises(SeedRangeError):
        evaluation_seeds(1, start=-1)
    with pytest.raises(SeedRangeError):
        collect("usb_insert", 1, tmp_path / "ds", env_factory=factory(), seed_start=1_000_000, progress=False)
    assert not (tmp_path / "ds").exists()


@pytest.fixture
def fake_envs(monkeypatch):
    import sys

    from fake_env import fake_envs_module

    import sata

    mod = fake_envs_module(fail_seeds={1})
    monkeypatch.setitem(sys.modules, "sata.envs", mod)
    monkeypatch.setattr(sata, "envs", mod, raising=False)
    return mod


def test_cli_collect(tmp_path, fake_envs, capsys):
    from sata.cli import main

    out = tmp_path / "ds"
    args = ["collect", "--task", "card_slide", "--episodes", "2", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    summary = "2 episodes (10 frames) of 'card_slide', 1 failed expert episodes skipped, seeds 0..2"
    assert summary in capsys.readouterr().out
    assert main([*args[:4], "3", *args[5:]]) == 0  # more episodes: continues with seed 3
    assert [e["seed"] for e in load_collection_metadata(out)["episodes"]] == [0, 2, 3]
    assert main(["collect", "--task", "usb_insert", "--episodes", "3", "--out", str(out), "--no-progress"]) == 2
    assert "holds a different collection" in capsys.readouterr().err
    assert main(["collect", "--task", "nope", "--episodes", "1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'nope'; known tasks: usb_insert, bulb_install, card_slide" in err
    assert not (tmp_path / "x").exists()


def test_parallel_collection_records_the_same_episodes(tmp_path):
    """workers=2: each worker records into its own shard, merged at the end; the recorded seeds, the failures
    and every frame are those of a one-process collection (only the episode order differs: shard by shard)."""
    from sata.data.collect_parallel import shards_dir

    make = factory(fail_seeds={1, 4})
    one, two = tmp_path / "one", tmp_path / "two"
    collect("usb_insert", 5, one, env_factory=make, repo_id=REPO, progress=False)
    collect("usb_insert", 5, two, env_factory=make, repo_id=REPO, progress=False, workers=2, commit_every=2)
    m1, m2 = load_collection_metadata(one), load_collection_metadata(two)
    assert sorted(e["seed"] for e in m2["episodes"]) == [e["seed"] for e in m1["episodes"]] == [0, 2, 3, 5, 6]
    assert m2["failed"] == m1["failed"] == [{"seed": 1, "end_event": "dropped"}, {"seed": 4, "end_event": "dropped"}]
    assert m2["collection_seeds"] == m1["collection_seeds"] == list(range(7))
    # Worker 0 ran the even seeds, worker 1 the odd ones: shard by shard in the merged dataset.
    assert [e["seed"] for e in m2["episodes"]] == [0, 2, 6, 3, 5]
    assert [e["episode_index"] for e in m2["episodes"]] == list(range(5)) and m2["workers"] == 2
    ds = load(two)
    assert ds.num_episodes == 5 and ds.num_frames == 25
    episodes = frames_by_episode(ds)
    for e in m2["episodes"]:
        assert_episode_matches(episodes[e["episode_index"]], e["seed"])
    assert [int(i) for i in ds.hf_dataset["index"]] == list(range(25))
    assert not shards_dir(two).exists()
    # The merged collection continues like any other (in one process).
    collect("usb_insert", 6, two, env_factory=make, repo_id=REPO, progress=False, workers=2)
    assert [e["seed"] for e in load_collection_metadata(two)["episodes"]][-1] == 7 and load(two).num_episodes == 6


def test_parallel_collection_resumes_after_a_worker_fails(tmp_path):
    """A worker that crashes mid-episode (seed 3, step 2) stops the run with its traceback; the rerun (with
    another number of workers) continues from the shards and ends with the episodes of an uninterrupted run."""
    root = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="collection worker 1 failed"):
        collect("usb_insert", 6, root, env_factory=factory(fail_seeds={1}, crash_at=(3, 2)), repo_id=REPO,
                progress=False, workers=2)  # fmt: skip
    assert not (root / SATA_META).exists()
    collect("usb_insert", 6, root, env_factory=factory(fail_seeds={1}), repo_id=REPO, progress=False, workers=3)
    meta = load_collection_metadata(root)
    assert sorted(e["seed"] for e in meta["episodes"]) == [0, 2, 3, 4, 5, 6]
    assert [f["seed"] for f in meta["failed"]] == [1] and meta["collection_seeds"] == list(range(7))
    ds = load(root)
    assert ds.num_episodes == 6
    episodes = frames_by_episode(ds)
    for e in meta["episodes"]:
        assert_episode_matches(episodes[e["episode_index"]], e["seed"])


def _fail_on_call(monkeypatch, owner, name: str, call: int, error: BaseException, counts=lambda *a: True) -> None:
    """``owner.name`` raises ``error`` on its ``call``-th call (1-based) among those ``counts(*args)`` selects,
    otherwise runs as before."""
    original = getattr(owner, name)
    calls = [0]

    def wrapped(*args, **kwargs):
        if counts(*args):
            calls[0] += 1
            if calls[0] == call:
                raise error
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, wrapped)


def _inject_inside_save_episode(monkeypatch, fault: str) -> type[BaseException]:
    """The third episode's ``save_episode`` is cut off: a full disk while its data parquet is written (pyarrow's
    own error: errno 28, no file name), or a Ctrl-C after the parquet is written, before LeRobot's metadata."""
    import pyarrow.parquet as pq
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    if fault == "disk_full":
        err = OSError(28, "Error writing bytes to file. Detail: [errno 28] No space left on device")
        data_file = lambda writer, *a: "/data/" in str(writer.where)  # noqa: E731
        _fail_on_call(monkeypatch, pq.ParquetWriter, "write_table", 3, err, data_file)
        return OSError
    _fail_on_call(monkeypatch, LeRobotDatasetMetadata, "save_episode", 3, KeyboardInterrupt())
    return KeyboardInterrupt


@pytest.mark.parametrize("fault", ["disk_full", "keyboard"])
def test_cut_off_inside_lerobot_save_episode_reports_the_cause_and_rolls_back(tmp_path, monkeypatch, fault):
    """The cause propagates (not LeRobot's half-consumed buffer's KeyError), the folder is rolled back in the same
    process (LeRobot opens it at once, with exactly the committed files), and a rerun resumes."""
    from sata.data.collect import _tracked_files

    root = tmp_path / "ds"
    with monkeypatch.context() as m:
        cause = _inject_inside_save_episode(m, fault)
        with pytest.raises(cause) as info:
            collect("usb_insert", 4, root, env_factory=factory(), repo_id=REPO, progress=False)
    if fault == "disk_full":
        assert info.value.errno == 28
    meta = load_collection_metadata(root)
    assert [e["seed"] for e in meta["episodes"]] == [0, 1] and meta["collection_seeds"] == [0, 1]
    assert _tracked_files(root) == meta["commit"]["files"]
    assert load(root).num_episodes == 2
    collect("usb_insert", 4, root, env_factory=factory(), repo_id=REPO, progress=False)
    ds = load(root)
    assert ds.num_episodes == 4 and [e["seed"] for e in load_collection_metadata(root)["episodes"]] == [0, 1, 2, 3]
    episodes = frames_by_episode(ds)
    for ep in range(4):
        assert_episode_matches(episodes[ep], seed=ep)


def test_cli_collect_full_disk_is_one_line(tmp_path, fake_envs, monkeypatch, capsys):
    from sata.cli import main

    out = tmp_path / "ds"
    args = ["collect", "--task", "card_slide", "--episodes", "3", "--out", str(out), "--no-progress"]
    with monkeypatch.context() as m:
        _inject_inside_save_episode(m, "disk_full")
        assert main(args) == 1
    err = capsys.readouterr().err  # (datasets' progress bars go to stderr too)
    want = (
        f"error: no space left on {out}; {out} keeps the 2 episodes committed before; rerun the same command to resume"
    )
    assert [line for line in err.splitlines() if "error" in line] == [want]
    assert main(args) == 0
    assert [e["seed"] for e in load_collection_metadata(out)["episodes"]] == [0, 2, 3]


def _reads_as_recorded(root, seeds) -> bool:
    """Whether LeRobot opens ``root`` and reads back every frame the fake env emitted for ``seeds``."""
    try:
        episodes = frames_by_episode(load(root))
        for ep, seed in enumerate(seeds):
            assert_episode_matches(episodes[ep], seed)
    except Exception:  # any failure to read, or a wrong frame
        return False
    return True


def _damage(path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    else:  # 16 bytes flipped across the middle half: same size, header and footer intact
        for i in np.linspace(len(data) // 4, 3 * len(data) // 4, 16).astype(int):
            data[i] ^= 0xFF
        path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("rel", "how", "old_commit"),
    [
        ("data/chunk-000/file-000.parquet", "truncate", False),  # an earlier commit's data
        ("data/chunk-000/file-001.parquet", "flip", False),  # the last commit's bytes
        ("data/chunk-000/file-000.parquet", "flip", False),  # an earlier commit's bytes, same size
        ("meta/episodes/chunk-000/file-001.parquet", "truncate", False),  # the episode index
        ("data/chunk-000/file-000.parquet", "truncate", True),  # a commit of an older version (no sizes, hashes)
    ],
)
def test_resume_refuses_damaged_committed_files(tmp_path, rel, how, old_commit):
    """Resuming over a damaged file would report more episodes while LeRobot cannot open the dataset: refused,
    naming the file, and nothing is recorded over it."""
    from sata.data.collect import CollectionDamagedError
    from sata.utils.io import atomic_write_json

    root = tmp_path / "ds"
    collect("usb_insert", 2, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    if old_commit:
        meta = load_collection_metadata(root)
        meta["commit"] = {k: meta["commit"][k] for k in ("id", "files", "snapshot")}
        atomic_write_json(root / SATA_META, meta)
    _damage(root / rel, how)
    assert not _reads_as_recorded(root, seeds=(0, 1))  # the reference: what LeRobot reads of it (if anything)
    with pytest.raises(CollectionDamagedError, match=rf"{root / rel}: .*(truncated|corrupted|not a readable parquet)"):
        collect("usb_insert", 3, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    assert len(load_collection_metadata(root)["episodes"]) == 2


def test_resume_repairs_a_damaged_info_json(tmp_path):
    """LeRobot's info.json is one of the files the commit keeps a copy of: a damaged one is restored."""
    root = tmp_path / "ds"
    collect("usb_insert", 1, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    _damage(root / "meta/info.json", "truncate")
    collect("usb_insert", 2, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    ds = load(root)
    assert ds.num_episodes == 2
    assert_episode_matches(frames_by_episode(ds)[1], seed=1)


def _as_mount_point(monkeypatch, root) -> None:
    """Makes ``root`` behave like a mount point (a Docker volume root): the kernel refuses to remove or rename
    it (EBUSY) and renames across it (EXDEV: another filesystem)."""
    import errno
    import os

    root = os.path.abspath(root)

    def inside(p) -> bool:
        p = os.path.abspath(p)
        return p == root or p.startswith(root + os.sep)

    def guard(original, two_paths: bool):
        def wrapped(src, dst=None, *args, **kwargs):
            paths = [src, dst] if two_paths else [src]
            if any(os.path.abspath(p) == root for p in paths):
                raise OSError(errno.EBUSY, os.strerror(errno.EBUSY), str(src))
            if two_paths and inside(src) != inside(dst):
                raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(src))
            return original(src, dst, *args, **kwargs) if two_paths else original(src, *args, **kwargs)

        return wrapped

    monkeypatch.setattr(os, "replace", guard(os.replace, True))
    monkeypatch.setattr(os, "rename", guard(os.rename, True))
    monkeypatch.setattr(os, "rmdir", guard(os.rmdir, False))


@pytest.mark.parametrize(("out", "how"), [("symlink", "create"), ("mount", "create"), ("mount", "merge")])
def test_out_is_a_mount_point_or_a_symlink_to_an_empty_folder(tmp_path, monkeypatch, out, how):
    """--out that cannot be removed or renamed over: the collection is built inside it and moved in, the folder
    (or the link) stays, nothing is left beside it, and the collection resumes there. ``merge``: the last step
    of ``workers=2`` (its shards recorded here in-process, which spawning workers would only make slower)."""
    from sata.data.collect_parallel import merge_shards, shards_dir

    target = tmp_path / "volume"
    target.mkdir()
    root = target
    if out == "symlink":
        root = tmp_path / "link"
        root.symlink_to(target)
    else:
        _as_mount_point(monkeypatch, root)
    if how == "merge":
        for k in (0, 1):
            collect("usb_insert", 1, shards_dir(root) / f"{k:02d}", env_factory=factory(steps=3), repo_id=REPO,
                    seed_start=k, progress=False)  # fmt: skip
        merge_shards(root, shards_dir(root), 2)
    else:
        collect("usb_insert", 2, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"volume", root.name})  # no staging, no shards
    names = {p.name for p in target.iterdir()}
    assert (out == "symlink") == root.is_symlink() and {"data", "meta"} <= names and not any(n[0] == "." for n in names)
    collect("usb_insert", 3, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    ds = load(root)
    assert ds.num_episodes == 3
    assert sorted(e["seed"] for e in load_collection_metadata(root)["episodes"]) == [0, 1, 2]


def test_creation_into_an_existing_folder_cut_off_is_cleared_on_the_rerun(tmp_path, monkeypatch):
    """Killed while the new collection moves into the existing folder (before its meta/sata.json): the rerun
    clears what came in and starts again, instead of refusing a non-empty folder."""
    import os

    root = tmp_path / "volume"
    root.mkdir()
    original = os.replace

    def cut_off(src, dst):
        if str(dst).endswith("meta/sata.json") and "sata.json.pending" in str(src):
            raise KeyboardInterrupt
        return original(src, dst)

    with monkeypatch.context() as m:
        m.setattr(os, "replace", cut_off)
        with pytest.raises(KeyboardInterrupt):
            collect("usb_insert", 1, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    assert (root / "meta").is_dir() and not (root / SATA_META).exists()
    collect("usb_insert", 1, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    assert load(root).num_episodes == 1 and not list(root.glob(".sata-incoming*"))


def test_a_second_collector_on_the_same_folder_is_refused(tmp_path):
    """While one process holds the folder (its flock, taken here as a running collector would), another
    collect is refused at once and writes nothing; once the first is gone, the folder is free."""
    import fcntl
    import os

    from sata.data.collect import CollectionBusyError

    root = tmp_path / "ds"
    collect("usb_insert", 1, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    before = sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))
    fd = os.open(root, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(CollectionBusyError, match=rf"{root}: another `sata collect` is recording into"):
            collect("usb_insert", 2, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    finally:
        os.close(fd)
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*")) == before
    collect("usb_insert", 2, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    assert load(root).num_episodes == 2


def test_another_repo_id_on_resume_is_refused(tmp_path):
    root = tmp_path / "ds"
    collect("usb_insert", 1, root, env_factory=factory(steps=3), repo_id=REPO, progress=False)
    with pytest.raises(CollectionMismatchError, match=r"recorded with --repo-id 'local/fake', not 'me/other'"):
        collect("usb_insert", 2, root, env_factory=factory(steps=3), repo_id="me/other", progress=False)
    collect("usb_insert", 2, root, env_factory=factory(steps=3), progress=False)  # none given: the recorded one
    assert load_collection_metadata(root)["repo_id"] == REPO and load(root).num_episodes == 2
