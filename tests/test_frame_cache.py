"""The frame cache (``sata.data.cache``) gives LeRobot's own samples, bit for bit: compared with an unpatched
``LeRobotDataset.__getitem__`` on a collected dataset (all episodes and an episode subset), through a
DataLoader with spawned workers (LeRobot's default context), and through ``make_dataset`` when the plugin's
hook is installed."""

from __future__ import annotations

import pickle

import pytest
import torch

from sata.data import cache


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    from sata.data.collect import collect

    return collect("card_slide", 2, tmp_path_factory.mktemp("fc") / "data", progress=False, commit_every=2)


def _assert_same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k, v in a.items():
        if isinstance(v, torch.Tensor):
            assert v.dtype == b[k].dtype and v.shape == b[k].shape and torch.equal(v, b[k]), k
        else:
            assert v == b[k], k


def _dataset(root, episodes=None, delta=None):
    from lerobot.datasets import LeRobotDataset

    delta = delta or {"action": [i / 30 for i in range(20)]}
    return LeRobotDataset("local/sata_card_slide", root=root, delta_timestamps=delta, episodes=episodes)


@pytest.mark.parametrize("episodes", [None, [1]])
def test_cached_samples_are_lerobots(dataset_root, episodes):
    ref_ds = _dataset(dataset_root, episodes)
    ds = _dataset(dataset_root, episodes)
    assert cache.attach_frame_cache(ds)
    assert isinstance(ds.reader, cache.CachedDatasetReader)
    keys = cache.cacheable_keys(ds)
    assert len(keys) == 7 and all(ds.reader._frame_cache[k].dtype == torch.uint8 for k in keys)
    n = len(ds)
    for i in [0, 1, n // 2, n - 2, n - 1]:
        _assert_same(ref_ds[i], ds[i])


def test_cached_image_history_is_lerobots(dataset_root):
    """Image keys in delta_timestamps (a history of frames) come from the cache, identical to LeRobot's."""
    delta = {"action": [i / 30 for i in range(5)], "observation.images.head": [-2 / 30, -1 / 30, 0.0]}
    ref_ds, ds = _dataset(dataset_root, delta=delta), _dataset(dataset_root, delta=delta)
    assert cache.attach_frame_cache(ds)
    for i in [0, 1, 7, len(ds) - 1]:
        _assert_same(ref_ds[i], ds[i])


def test_size_limit_and_pickling(dataset_root):
    ds = _dataset(dataset_root)
    assert not cache.attach_frame_cache(ds, max_bytes=1)  # too large: LeRobot's own reader stays
    assert not isinstance(ds.reader, cache.CachedDatasetReader)
    assert cache.attach_frame_cache(ds, max_bytes=1, force=True)
    again = pickle.loads(pickle.dumps(ds))  # what a spawned DataLoader worker receives
    assert isinstance(again.reader, cache.CachedDatasetReader)
    _assert_same(ds[3], again[3])


def test_spawned_workers_give_the_same_batches(dataset_root):
    ref_ds, ds = _dataset(dataset_root), _dataset(dataset_root)
    assert cache.attach_frame_cache(ds)
    idx = list(range(0, len(ds), 37))[:8]
    sub_ref, sub = torch.utils.data.Subset(ref_ds, idx), torch.utils.data.Subset(ds, idx)
    ref = next(iter(torch.utils.data.DataLoader(sub_ref, batch_size=len(idx), num_workers=0)))
    loader = torch.utils.data.DataLoader(sub, batch_size=len(idx), num_workers=1, multiprocessing_context="spawn")
    new = next(iter(loader))
    _assert_same(ref, new)


def test_make_dataset_hook(dataset_root, monkeypatch):
    """The hook the plugin installs caches the dataset lerobot-train makes; SATA_FRAME_CACHE=0 switches it off."""
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets import factory

    from sata.policies.sata import SataConfig

    policy = SataConfig(method="vision_only", device="cpu")
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/sata_card_slide", root=str(dataset_root)),
                              policy=policy)  # fmt: skip
    cache.uninstall_lerobot_hook()
    try:
        monkeypatch.setenv(cache.ENV, "0")
        assert not cache.install_lerobot_hook()
        assert not isinstance(factory.make_dataset(cfg).reader, cache.CachedDatasetReader)
        monkeypatch.setenv(cache.ENV, "auto")
        assert cache.install_lerobot_hook()
        ds = factory.make_dataset(cfg)
        assert isinstance(ds.reader, cache.CachedDatasetReader)
        monkeypatch.setenv(cache.ENV, "0")  # read at make_dataset time, too
        assert not isinstance(factory.make_dataset(cfg).reader, cache.CachedDatasetReader)
    finally:
        cache.uninstall_lerobot_hook()


def test_uint8_samples_are_lerobots_after_lerobot_trains_division(dataset_root):
    """uint8_images: the cached images come out (C, H, W) uint8; lerobot-train's own ``.to(float32) / 255.0`` of
    them gives LeRobot's float samples bit for bit, and every other key is LeRobot's unchanged."""
    ref_ds, ds = _dataset(dataset_root), _dataset(dataset_root)
    assert cache.attach_frame_cache(ds, uint8_images=True)
    keys = set(cache.cacheable_keys(ds))
    assert keys <= set(ds.meta.camera_keys)  # the keys lerobot-train's loop converts
    for i in [0, 5, len(ds) - 1]:
        ref, new = ref_ds[i], ds[i]
        assert list(ref) == list(new)
        for k in keys:
            assert new[k].dtype == torch.uint8 and new[k].shape == ref[k].shape, k
            assert torch.equal(new[k].to(dtype=torch.float32) / 255.0, ref[k]), k
        _assert_same({k: v for k, v in ref.items() if k not in keys}, {k: v for k, v in new.items() if k not in keys})
    # what a spawned DataLoader worker receives keeps the setting
    assert pickle.loads(pickle.dumps(ds))[3]["observation.images.head"].dtype == torch.uint8


def test_uint8_images_refused_with_image_transforms(dataset_root):
    from lerobot.datasets import LeRobotDataset
    from lerobot.transforms.transforms import ImageTransforms, ImageTransformsConfig

    ds = LeRobotDataset("local/sata_card_slide", root=dataset_root,
                        image_transforms=ImageTransforms(ImageTransformsConfig(enable=True)))  # fmt: skip
    assert cache.attach_frame_cache(ds, uint8_images=True)
    assert not ds.reader._uint8_images and ds[0]["observation.images.head"].dtype == torch.float32


def test_lerobot_train_is_recognised_and_still_divides_uint8_cameras():
    """uint8 samples are only handed to LeRobot's training loop; the pinned LeRobot's loop must still turn a uint8
    camera key into float32 / 255 (if an upgrade drops that, this fails rather than training on 0..255)."""
    import inspect

    from lerobot.scripts import lerobot_train

    src = inspect.getsource(lerobot_train.train)
    assert "for cam_key in dataset.meta.camera_keys:" in src
    assert "batch[cam_key].dtype == torch.uint8" in src
    assert "batch[cam_key].to(dtype=torch.float32) / 255.0" in src
    assert src.index("/ 255.0") < src.index("batch = preprocessor(batch)")
    assert not cache.called_from_lerobot_train()
    scope = {"probe": cache.called_from_lerobot_train}
    exec(compile("def train():\n    return probe()\n", lerobot_train.__file__, "exec"), scope)
    assert scope["train"]()


def test_episode_bounds_match_lerobots_rows(dataset_root):
    ds = _dataset(dataset_root)
    bounds = cache.episode_bounds(ds.meta)
    assert len(bounds) == ds.meta.total_episodes == 2
    for i, (a, b) in enumerate(bounds):
        row = ds.meta.episodes[i]
        assert (a, b) == (row["dataset_from_index"], row["dataset_to_index"])


def test_default_size_limit_follows_memory(tmp_path, monkeypatch):
    """The default limit is half of MemAvailable (a hand-written /proc/meminfo), within 80 % of shm, >= 4 GB."""
    monkeypatch.delenv(cache.ENV_MAX_GB, raising=False)
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       25000000 kB\nMemAvailable:   20000000 kB\n")
    shm_free = 10**15  # effectively unlimited: statvfs of tmp_path is replaced below
    monkeypatch.setattr(cache, "_free_bytes", lambda path: shm_free)
    assert cache.default_max_bytes(str(meminfo)) == 10_000_000 * 1024
    shm_free = 6 * 2**30  # shm smaller than half the memory: 80 % of it
    assert cache.default_max_bytes(str(meminfo)) == int(0.8 * 6 * 2**30)
    meminfo.write_text("MemAvailable:   1000000 kB\n")  # little memory: the 4 GB floor
    assert cache.default_max_bytes(str(meminfo)) == 4 * 2**30
    assert cache.default_max_bytes(str(tmp_path / "absent")) == 4 * 2**30  # unreadable: the floor
    monkeypatch.setenv(cache.ENV_MAX_GB, "8")
    assert cache.default_max_bytes(str(meminfo)) == 8 * 2**30
    monkeypatch.setenv(cache.ENV_MAX_GB, "lots")
    with pytest.raises(ValueError, match="SATA_FRAME_CACHE_MAX_GB='lots'"):
        cache.default_max_bytes(str(meminfo))
