"""glibc malloc settings for CPU training: keep freed memory for reuse instead of returning it to the OS.

Why: a training step allocates and frees the same large activations (a 64 x 16 x 32 x 32 float map is 4 MiB)
every step. glibc serves blocks above its mmap threshold (128 KiB at start, raised dynamically up to 32 MiB)
with fresh ``mmap`` pages and unmaps them on free, so each step touches new pages and pays a page fault per
4 KiB, which in a virtual machine is expensive: on the development VM one such copy took 12 ms instead of 2.
With a fixed mmap threshold of 32 MiB (glibc's maximum), a trim threshold of 512 MiB and 64 MiB of top
padding, those blocks come from the heap and are reused across steps (the PyTorch performance guide's advice,
reached with jemalloc or tcmalloc there; this needs no extra library). The process keeps up to 512 MiB of freed
memory for reuse. Values and results are unchanged; only where memory comes from.

``tune_glibc_malloc()`` applies it once per process (Linux with glibc only; elsewhere, or with the environment
variable ``SATA_MALLOC_TUNING=0``, it does nothing) and says whether it did.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import sys

# mallopt parameters (glibc's malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3

SETTINGS = {M_MMAP_THRESHOLD: 32 << 20, M_TRIM_THRESHOLD: 512 << 20, M_TOP_PAD: 64 << 20}  # bytes


@functools.cache
def tune_glibc_malloc() -> bool:
    """Applies ``SETTINGS`` with ``mallopt`` (once per process). False where not applied: not Linux, not glibc
    (musl has no tunable mallopt), or ``SATA_MALLOC_TUNING=0``."""
    disabled = os.environ.get("SATA_MALLOC_TUNING", "1").strip().lower() in ("0", "false", "no")
    if disabled or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.gnu_get_libc_version  # noqa: B018  (glibc only: raises AttributeError elsewhere)
    except (OSError, AttributeError):
        return False
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return all(libc.mallopt(param, value) == 1 for param, value in SETTINGS.items())
