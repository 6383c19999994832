"""``lerobot-train``, unchanged, with one data-loading fix: ``python -m sata.experiments.train_entry ARGS``.

Why. LeRobot 0.6.1 reads the action chunk of a sample (``delta_timestamps``, 20 or 100 future actions) with
``hf_dataset[key][indices]``; with the ``datasets`` version pinned here that decodes every column of those rows,
the seven PNG images included, only to keep ``action``. Measured on usb_insert data (2 cores): 100 ms a sample
with the action chunk against 4.8 ms without it, 147 PNG decodes per sample; a batch of 32 spent 1.7 s in data
loading against 0.3 s in the update. The fix reads the numeric columns straight from the Arrow table (no
decoding) and gives the same tensors (``tests/test_benchmark_e2e.py`` checks it); anything else (image
columns, a dataset with an index mapping) goes through LeRobot's own code. Training is otherwise LeRobot's
``lerobot.scripts.lerobot_train.main``: the same parser, flags, checkpoints and resume.
"""

from __future__ import annotations

import numpy as np


def _arrow_rows(table, key: str, rows: list[int]):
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


def fast_query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
    """Drop-in for ``DatasetReader._query_hf_dataset`` that does not decode images to read actions."""
    import torch

    ds = self.hf_dataset
    if getattr(ds, "_indices", None) is not None:
        return _ORIGINAL(self, query_indices)
    result: dict = {}
    rest: dict[str, list[int]] = {}
    for key, q_idx in query_indices.items():
        if key in self._meta.video_keys:
            continue
        rows = q_idx if self._absolute_to_relative_idx is None else [self._absolute_to_relative_idx[i] for i in q_idx]
        values = None if key in self._meta.camera_keys else _arrow_rows(ds.data, key, list(rows))
        if values is None:
            rest[key] = q_idx
        else:
            result[key] = torch.from_numpy(np.array(values))  # a copy: Arrow's buffers are read-only
    if rest:
        result.update(_ORIGINAL(self, rest))
    return result


_ORIGINAL = None


def install() -> None:
    global _ORIGINAL
    from lerobot.datasets import dataset_reader

    if _ORIGINAL is None:
        _ORIGINAL = dataset_reader.DatasetReader._query_hf_dataset
        dataset_reader.DatasetReader._query_hf_dataset = fast_query_hf_dataset


def main() -> None:
    install()
    from lerobot.scripts.lerobot_train import main as lerobot_train_main

    lerobot_train_main()


if __name__ == "__main__":
    main()
