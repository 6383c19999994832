"""Training data path: decode a dataset's images once, into memory, instead of once per sample.

Why. LeRobot 0.6.1 stores ``"dtype": "image"`` features as PNG in the data parquet and decodes every image of a
sample in ``DatasetReader.get_item`` (``hf_dataset[idx]``: PIL decode, then ``ToTensor``). Our samples carry
seven images (two 64 x 64 cameras, five 16 x 16 tactile pads), so a batch of 64 is 448 PNG decodes, done again
every epoch; with ``--num_workers=0`` that is most of ``data_s`` in ``lerobot-train``'s log.

What. ``attach_frame_cache(dataset)`` decodes every image of a ``LeRobotDataset`` once, with the dataset's own
decoder (the feature's ``decode_example``, as LeRobot's formatter does), into one uint8 tensor per image key,
(N, H, W, C): 28 KB a frame here, about 360 MB for 12.5k frames. The tensors are put in shared memory before
the DataLoader starts its workers, so the workers share them (copy-on-write under ``fork``, by file descriptor
under LeRobot's default ``spawn``). The dataset's reader becomes a ``CachedDatasetReader`` (a subclass of
LeRobot's ``DatasetReader``, so it pickles to spawned workers by reference to this module), whose ``get_item``
reads the other columns straight from Arrow without touching the image columns, converts the cached image
exactly as ``ToTensor`` does (``uint8 -> float32, / 255``, HWC -> CHW) and otherwise follows LeRobot's
``get_item`` step by step (delta-timestamp queries, padding, videos, image transforms, depth units, task).
The numeric columns (state, action, indices, timestamps) are held as tensors too (``build_column_cache``, a few
MB), so a sample does not go through ``datasets``' row formatting at all: 2.2 -> 1.1 ms a sample (640 random
samples with a 20-step action chunk, one core, session 5); what is left is mostly converting the seven images to
float. ``tests/test_frame_cache.py`` checks that every sample is LeRobot's own, bit for bit.

Inside ``lerobot-train`` (session 17) two more things go: the worker hands the cached images over as (C, H, W)
uint8, since LeRobot's loop divides every uint8 camera key of the batch by 255 itself (the same float32 values,
a quarter of the bytes through shared memory, no per-sample conversion); and each episode's bounds are read
once instead of formatting a row of ``meta.episodes`` (with every image key's statistics) per sample. CPU time
of a worker's batch of 64 with a 20-step chunk: ``card_slide`` 33.8 -> 15.1 ms (see docs/benchmarks.md).
Outside ``lerobot-train`` (a dataset used directly) samples stay float32, as LeRobot's own.

How it is switched on. Importing ``lerobot_policy_sata`` (LeRobot imports it at the start of every CLI, to
register ``--policy.type=sata``) calls ``install_lerobot_hook()``: LeRobot's ``make_dataset`` then attaches the
cache to the training dataset it returns. This applies to every policy trained in that environment (the
dataset does not know the policy). Environment variables:

- ``SATA_FRAME_CACHE``: ``auto`` (default: cache when the decoded images fit in ``SATA_FRAME_CACHE_MAX_GB``),
  ``1`` (always), ``0`` (never: LeRobot's own data path, apart from ``sata.experiments.train_entry``'s
  action-chunk fix).
- ``SATA_FRAME_CACHE_MAX_GB``: the size limit of ``auto``. Default: half of the memory available when the
  dataset is opened (``MemAvailable`` of ``/proc/meminfo``), capped by 80 % of the free space of ``/dev/shm``
  (the shared memory the cache lives in), and never under 4 GB (``default_max_bytes``). Session 22 found the
  old fixed 4 GB too small for 600 ``usb_mate`` demonstrations (4.9 GB of images): without the cache a step
  took 3.2 s instead of 0.08 s.
- ``SATA_FRAME_CACHE_UINT8``: ``0`` keeps float32 samples inside ``lerobot-train`` too (default: uint8 there,
  unless the dataset has image transforms, which run on float images).

Not cached: the splits of ``--dataset.eval_split > 0`` (LeRobot opens them itself), video features (they
are decoded by LeRobot's video path as before), depth images, datasets with an index
mapping (``hf_dataset`` with ``_indices``), streaming and multi-datasets.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

ENV = "SATA_FRAME_CACHE"
ENV_MAX_GB = "SATA_FRAME_CACHE_MAX_GB"
DEFAULT_MAX_GB = 4.0  # the floor of the default limit (and the limit where memory cannot be read)
AVAILABLE_FRACTION = 0.5  # of MemAvailable, for the default limit
SHM_FRACTION = 0.8  # of /dev/shm's free space, for the default limit

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------------------
# Numeric columns straight from Arrow (the action chunk of a sample without decoding its images)


def arrow_rows(table, key: str, rows: list[int]):
    """(len(rows), ...) numpy array of a numeric (or fixed-length list) column, or None if it is not one."""
    import pyarrow as pa

    col = table.column(key).take(pa.array(rows, type=pa.int64())).combine_chunks()
    t = col.type
    if pa.types.is_list(t) or pa.types.is_fixed_size_list(t) or pa.types.is_large_list(t):
        vt = t.value_type
        if not (pa.types.is_floating(vt) or pa.types.is_integer(vt)) or col.null_count:
            return None
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(rows), -1) if len(rows) else flat.reshape(0, 0)
    if pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_boolean(t):
        return col.to_numpy(zero_copy_only=False)
    return None


def query_hf_dataset_fast(reader, query_indices: dict[str, list[int]], fallback: Callable) -> dict:
    """``DatasetReader._query_hf_dataset`` for numeric columns read from Arrow; the other keys (image columns,
    anything Arrow cannot give as numbers) go to ``fallback(reader, {key: indices})``."""
    ds = reader.hf_dataset
    if getattr(ds, "_indices", None) is not None:
        return fallback(reader, query_indices)
    result: dict = {}
    rest: dict[str, list[int]] = {}
    to_rel = reader._absolute_to_relative_idx
    for key, q_idx in query_indices.items():
        if key in reader._meta.video_keys:
            continue
        rows = q_idx if to_rel is None else [to_rel[i] for i in q_idx]
        values = None if key in reader._meta.camera_keys else arrow_rows(ds.data, key, list(rows))
        if values is None:
            rest[key] = q_idx
        else:
            result[key] = torch.from_numpy(np.array(values))  # a copy: Arrow's buffers are read-only
    if rest:
        result.update(fallback(reader, rest))
    return result


# ------------------------------------------------------------------------------------------------
# The cache


def _image_to_float(frame: torch.Tensor) -> torch.Tensor:
    """(H, W, C) uint8 -> (C, H, W) float32 in [0, 1], exactly as torchvision's ``ToTensor`` on the PIL image."""
    return frame.permute(2, 0, 1).contiguous().to(dtype=torch.float32).div(255)


def _image_to_chw_uint8(frame: torch.Tensor) -> torch.Tensor:
    """(H, W, C) uint8 -> (C, H, W) uint8: ``_image_to_float`` without the ``/ 255``, which ``lerobot-train``'s
    loop applies to a uint8 camera key of the whole batch (``.to(torch.float32) / 255.0``, the same values)."""
    return frame.permute(2, 0, 1).contiguous()


def cacheable_keys(dataset) -> list[str]:
    """The image keys of ``dataset`` stored as images in its parquet (not videos, not depth)."""
    meta = dataset.meta
    depth = set(getattr(meta, "depth_keys", []) or [])
    return [k for k in meta.image_keys if k not in depth]


def decoded_bytes(dataset, keys: list[str]) -> int:
    """Bytes of the uint8 cache of ``keys`` over the dataset's frames."""
    per_frame = sum(int(np.prod(dataset.meta.features[k]["shape"])) for k in keys)
    return per_frame * dataset.num_frames


def build_frame_cache(hf_dataset, keys: list[str]) -> dict[str, torch.Tensor]:
    """key -> (N, H, W, C) uint8 tensor of every row's decoded image (row order of ``hf_dataset``), decoded
    with the column's own ``datasets.Image`` feature, as LeRobot's formatter does. Raises ValueError for an
    image that is not 8-bit (RGB, RGBA or L)."""
    table = hf_dataset.data
    cache: dict[str, torch.Tensor] = {}
    for key in keys:
        feature = hf_dataset.features[key]
        column = table.column(key)
        n = len(column)
        out: torch.Tensor | None = None
        i = 0
        for chunk in column.chunks:
            for value in chunk.to_pylist():
                img = feature.decode_example(value)
                if img.mode not in ("RGB", "RGBA", "L"):
                    raise ValueError(f"{key}: PIL mode {img.mode!r} is not an 8-bit image")
                arr = np.array(img, np.uint8, copy=True)
                if arr.ndim == 2:
                    arr = arr[:, :, None]
                if out is None:
                    out = torch.empty((n, *arr.shape), dtype=torch.uint8)
                out[i] = torch.from_numpy(arr)
                i += 1
        if out is None:
            out = torch.empty((0, 0, 0, 0), dtype=torch.uint8)
        cache[key] = out
    return cache


def build_column_cache(hf_dataset, skip: set[str]) -> dict[str, torch.Tensor]:
    """key -> (N, ...) tensor of every numeric column of ``hf_dataset`` not in ``skip`` (scalars and fixed-width
    lists of numbers, no nulls), in the column's Arrow dtype. Other columns (strings, nested, nullable) are left
    out and read from ``datasets`` as before."""
    table = hf_dataset.data
    n = table.num_rows
    out: dict[str, torch.Tensor] = {}
    for key in hf_dataset.column_names:
        if key in skip:
            continue
        values = arrow_rows(table, key, list(range(n)))
        if values is None or values.dtype == object:
            continue
        out[key] = torch.from_numpy(np.array(values))  # a copy: Arrow's buffers are read-only
    return out


def _as_torch_tensor(column: torch.Tensor, idx: int) -> torch.Tensor:
    """Row ``idx`` of a cached column as ``datasets``' torch formatting gives it (``torch.tensor`` of the Python
    value: floats as float32, integers as int64, booleans as bool), a fresh tensor."""
    v = column[idx]
    if v.is_floating_point():
        return v.to(torch.float32, copy=True)
    if v.dtype == torch.bool:
        return v.clone()
    return v.to(torch.int64, copy=True)


def _mode(env: str = ENV) -> str:
    """``env``'s setting: "auto" (unset or empty), "1" or "0" (also as true/on/yes, false/off/no), else as given."""
    mode = os.environ.get(env, "auto").strip().lower()
    return {"": "auto", "true": "1", "on": "1", "yes": "1", "false": "0", "off": "0", "no": "0"}.get(mode, mode)


def _mem_available_bytes(meminfo: str = "/proc/meminfo") -> int | None:
    """``MemAvailable`` of ``meminfo`` in bytes, or None where it cannot be read (not Linux)."""
    try:
        with open(meminfo) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # the file gives kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _free_bytes(path: str) -> int | None:
    try:
        st = os.statvfs(path)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def default_max_bytes(meminfo: str = "/proc/meminfo", shm: str = "/dev/shm") -> int:
    """The size limit of ``SATA_FRAME_CACHE=auto``: ``SATA_FRAME_CACHE_MAX_GB`` where set, else half of the
    available memory, at most 80 % of ``shm``'s free space, at least ``DEFAULT_MAX_GB``."""
    env = os.environ.get(ENV_MAX_GB, "").strip()
    if env:
        try:
            return int(float(env) * 2**30)
        except ValueError:
            raise ValueError(f"{ENV_MAX_GB}={env!r}: expected a number of GB, e.g. 8") from None
    floor = int(DEFAULT_MAX_GB * 2**30)
    avail = _mem_available_bytes(meminfo)
    if avail is None:
        return floor
    limit = int(AVAILABLE_FRACTION * avail)
    shm_free = _free_bytes(shm)
    if shm_free is not None:
        limit = min(limit, int(SHM_FRACTION * shm_free))
    return max(floor, limit)


def attach_frame_cache(dataset, max_bytes: int | None = None, force: bool = False, uint8_images: bool = False) -> bool:
    """Decodes the images of a ``LeRobotDataset`` once and makes its reader serve samples from that cache.
    Returns whether the cache is now in use (False, with the reason logged, where it does not apply or the
    decoded images would exceed ``max_bytes``, default ``default_max_bytes()``). ``force`` ignores the
    size limit. ``uint8_images``: the cached images come out as (C, H, W) uint8, for a consumer that divides
    by 255 itself (``lerobot-train``'s loop does; see ``_make_dataset_with_cache``); refused (False kept) when
    the dataset has image transforms, which run on float images."""
    from lerobot.datasets import LeRobotDataset

    if not isinstance(dataset, LeRobotDataset):
        log.info("frame cache: %s is not a LeRobotDataset; not cached", type(dataset).__name__)
        return False
    reader = dataset._ensure_reader()
    if reader.hf_dataset is None:
        reader.load_and_activate()
    if uint8_images and reader._image_transforms is not None:
        log.info("frame cache: image transforms run on float images; samples stay float32")
        uint8_images = False
    if isinstance(reader, CachedDatasetReader):
        reader._uint8_images = uint8_images
        return True
    if getattr(reader.hf_dataset, "_indices", None) is not None:
        log.info("frame cache: the dataset has an index mapping; not cached")
        return False
    keys = [k for k in cacheable_keys(dataset) if k in reader.hf_dataset.column_names]
    if not keys:
        return False
    size = decoded_bytes(dataset, keys)
    if max_bytes is None:
        max_bytes = default_max_bytes()
    if size > max_bytes and not force:
        log.warning("frame cache: %.2f GB of decoded images exceeds %.2f GB (set %s to raise it; without the cache "
                    "every sample decodes its PNGs, many times slower); not cached",
                    size / 2**30, max_bytes / 2**30, ENV_MAX_GB)  # fmt: skip
        return False
    t0 = time.perf_counter()
    try:
        cache = build_frame_cache(reader.hf_dataset, keys)
        columns = build_column_cache(reader.hf_dataset, set(keys))
        for t in (*cache.values(), *columns.values()):
            t.share_memory_()  # before the DataLoader's workers start: one copy for all of them
    except (ValueError, RuntimeError, OSError) as e:
        log.warning("frame cache: not cached (%s)", e)
        return False
    reader.__class__ = CachedDatasetReader
    reader._frame_cache = cache
    reader._column_cache = columns
    reader._rest_view = None
    reader._uint8_images = uint8_images
    reader._episode_bounds = episode_bounds(reader._meta)
    log.info("frame cache: %d frames x %d images decoded once in %.1f s (%.0f MB, shared memory%s)",
             dataset.num_frames, len(keys), time.perf_counter() - t0, size / 2**20,
             ", uint8 samples" if uint8_images else "")  # fmt: skip
    return True


def episode_bounds(meta) -> list[tuple[int, int]]:
    """(dataset_from_index, dataset_to_index) of each row of ``meta.episodes`` (row ``i`` is what LeRobot reads
    for episode ``i``), read once column by column. LeRobot's ``_get_query_indices`` reads
    ``meta.episodes[ep_idx]`` for every sample, which formats the episode's whole row (per-feature statistics
    of every image key): a sixth of a worker's time on ``usb_mate`` (py-spy, session 17)."""
    eps = meta.episodes
    return [(int(a), int(b)) for a, b in zip(eps["dataset_from_index"], eps["dataset_to_index"], strict=True)]


def _make_reader_class():
    from lerobot.datasets.dataset_reader import DatasetReader
    from lerobot.datasets.io_utils import hf_transform_to_torch

    class CachedDatasetReader(DatasetReader):
        """LeRobot's ``DatasetReader`` serving images from ``_frame_cache`` (see ``attach_frame_cache``)."""

        _frame_cache: dict[str, torch.Tensor]
        _column_cache: dict[str, torch.Tensor]  # the numeric columns (build_column_cache)
        _rest_view = None
        _uint8_images = False  # (C, H, W) uint8 images instead of float32 (attach_frame_cache's uint8_images)
        _episode_bounds: list[tuple[int, int]] | None = None

        def _image(self, frame: torch.Tensor) -> torch.Tensor:
            return _image_to_chw_uint8(frame) if self._uint8_images else _image_to_float(frame)

        def _get_query_indices(self, abs_idx: int, ep_idx: int):
            """LeRobot 0.6.1's ``DatasetReader._get_query_indices`` with the episode's bounds from
            ``_episode_bounds`` instead of a formatted row of ``meta.episodes``."""
            if self._episode_bounds is None or not 0 <= ep_idx < len(self._episode_bounds):
                return DatasetReader._get_query_indices(self, abs_idx, ep_idx)
            ep_start, ep_end = self._episode_bounds[ep_idx]
            query_indices = {
                key: [max(ep_start, min(ep_end - 1, abs_idx + delta)) for delta in delta_idx]
                for key, delta_idx in self.delta_indices.items()
            }
            padding = {
                f"{key}_is_pad": torch.BoolTensor(
                    [(abs_idx + delta < ep_start) | (abs_idx + delta >= ep_end) for delta in delta_idx]
                )
                for key, delta_idx in self.delta_indices.items()
            }
            return query_indices, padding

        def __getstate__(self):
            state = dict(self.__dict__)
            state["_rest_view"] = None  # rebuilt on first use in each process
            return state

        def _row(self, idx: int) -> dict:
            """``hf_dataset[idx]`` without decoding the cached image columns; the cached numeric columns are
            indexed in memory (``datasets``' row formatting cost about 1 ms a sample)."""
            if self._rest_view is None:
                names = self.hf_dataset.column_names
                rest = [c for c in names if c not in self._frame_cache and c not in self._column_cache]
                view = self.hf_dataset.with_transform(hf_transform_to_torch, columns=rest) if rest else None
                self._rest_view = (view, names)
            view, names = self._rest_view
            row = view[idx] if view is not None else {}
            frames, columns = self._frame_cache, self._column_cache
            return {k: (self._image(frames[k][idx]) if k in frames else
                        _as_torch_tensor(columns[k], idx) if k in columns else row[k])
                    for k in names}  # fmt: skip

        def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
            def images_or_lerobot(reader, rest: dict[str, list[int]]) -> dict:
                out, other = {}, {}
                to_rel = reader._absolute_to_relative_idx
                for key, q_idx in rest.items():
                    if key in reader._frame_cache:
                        rows = q_idx if to_rel is None else [to_rel[i] for i in q_idx]
                        out[key] = torch.stack([reader._image(reader._frame_cache[key][r]) for r in rows])
                    else:
                        other[key] = q_idx
                if other:
                    out.update(DatasetReader._query_hf_dataset(reader, other))
                return out

            # Cached numeric columns: one index of the in-memory tensor, the values and dtype that
            # query_hf_dataset_fast reads from Arrow.
            cached, rest = {}, {}
            to_rel = self._absolute_to_relative_idx
            for key, q_idx in query_indices.items():
                if key in self._column_cache and key not in self._meta.video_keys:
                    rows = q_idx if to_rel is None else [to_rel[i] for i in q_idx]
                    cached[key] = self._column_cache[key][torch.as_tensor(rows, dtype=torch.long)]
                else:
                    rest[key] = q_idx
            if rest:
                cached.update(query_hf_dataset_fast(self, rest, images_or_lerobot))
            return cached

        def get_item(self, idx) -> dict:
            """LeRobot 0.6.1's ``DatasetReader.get_item`` with the row read by ``_row``."""
            from lerobot.datasets.dataset_reader import DEPTH_METER_UNIT, MM_PER_METRE

            item = self._row(idx)
            ep_idx = item["episode_index"].item()
            abs_idx = item["index"].item()

            query_indices = None
            if self.delta_indices is not None:
                query_indices, padding = self._get_query_indices(abs_idx, ep_idx)
                query_result = self._query_hf_dataset(query_indices)
                item = {**item, **padding}
                for key, val in query_result.items():
                    item[key] = val

            if len(self._meta.video_keys) > 0:
                current_ts = item["timestamp"].item()
                query_timestamps = self._get_query_timestamps(current_ts, query_indices)
                video_frames = self._query_videos(query_timestamps, ep_idx)
                item = {**video_frames, **item}

            if self._image_transforms is not None:
                for cam in self._meta.camera_keys:
                    if cam in self._meta.depth_keys:
                        continue
                    item[cam] = self._image_transforms(item[cam])

            for key, stored_unit in self._image_depth_units.items():
                if key in item and stored_unit is not None and stored_unit != self._depth_output_unit:
                    item[key] = (
                        item[key] * MM_PER_METRE if stored_unit == DEPTH_METER_UNIT else item[key] / MM_PER_METRE
                    )

            task_idx = item["task_index"].item()
            item["task"] = self._meta.tasks.iloc[task_idx].name
            return item

    CachedDatasetReader.__module__ = __name__
    CachedDatasetReader.__qualname__ = "CachedDatasetReader"
    return CachedDatasetReader


CachedDatasetReader = _make_reader_class()


# ------------------------------------------------------------------------------------------------
# lerobot-train: the cache on the training dataset LeRobot makes

_ORIGINAL_MAKE_DATASET = None
ENV_UINT8 = "SATA_FRAME_CACHE_UINT8"  # "0": float32 samples from the cache even inside lerobot-train


def called_from_lerobot_train() -> bool:
    """Whether LeRobot's ``lerobot_train.train`` is on the call stack: its loop turns every uint8 camera key of a
    batch into float32 (``.to(dtype=torch.float32) / 255.0``) before the preprocessor, so the cache can hand its
    images over as uint8 (a quarter of the bytes through the DataLoader's shared memory, and no per-sample
    float conversion in the worker; tests/test_frame_cache.py checks the pinned LeRobot still does this)."""
    frame = sys._getframe(1)
    while frame is not None:
        code = frame.f_code
        if code.co_name == "train" and code.co_filename.replace(os.sep, "/").endswith("scripts/lerobot_train.py"):
            return True
        frame = frame.f_back
    return False


def _make_dataset_with_cache(cfg):
    dataset = _ORIGINAL_MAKE_DATASET(cfg)
    mode = _mode()
    if getattr(getattr(cfg, "dataset", None), "eval_split", 0.0):
        # make_train_eval_datasets discards this dataset and opens the two splits itself: nothing to cache.
        log.info("frame cache: not used with dataset.eval_split > 0")
    elif mode != "0":
        uint8 = _mode(ENV_UINT8) != "0" and called_from_lerobot_train()
        attach_frame_cache(dataset, force=mode == "1", uint8_images=uint8)
    return dataset


def install_lerobot_hook() -> bool:
    """Wraps ``lerobot.datasets.factory.make_dataset`` (which ``lerobot-train`` calls through
    ``make_train_eval_datasets``) so that the dataset it returns gets the frame cache. Idempotent; does
    nothing when ``SATA_FRAME_CACHE=0``. Returns whether the hook is installed."""
    global _ORIGINAL_MAKE_DATASET
    if _mode() == "0":
        return False
    from lerobot.datasets import factory

    if _ORIGINAL_MAKE_DATASET is None:
        _ORIGINAL_MAKE_DATASET = factory.make_dataset
        factory.make_dataset = _make_dataset_with_cache
    return True


def uninstall_lerobot_hook() -> None:
    global _ORIGINAL_MAKE_DATASET
    if _ORIGINAL_MAKE_DATASET is not None:
        from lerobot.datasets import factory

        factory.make_dataset = _ORIGINAL_MAKE_DATASET
        _ORIGINAL_MAKE_DATASET = None
