"""Constants that survive dtype round trips: float64 masters behind float32-or-other buffers."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class ExactConstantsModule(nn.Module):
    """An ``nn.Module`` whose constant buffers are computed in float64 and kept as float64 masters.

    Every ``.to()``, ``.float()``, ``.double()`` or device move rebuilds the buffers from the masters,
    so ``.float().double()`` gives the exact float64 constants back instead of float32-rounded ones.
    The buffers are not saved in a state dict: they are a function of the module's configuration.
    """

    def register_exact_buffer(self, name: str, value: Tensor, dtype: torch.dtype = torch.float32) -> None:
        masters = self.__dict__.setdefault("_exact_masters", {})
        masters[name] = value.detach().to(device="cpu", dtype=torch.float64)
        self.register_buffer(name, value.detach().to(dtype), persistent=False)

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        for name, master in self.__dict__.get("_exact_masters", {}).items():
            current = self._buffers[name]
            self._buffers[name] = master.to(device=current.device, dtype=current.dtype)
        self._constants_moved()
        return self

    def _constants_moved(self) -> None:
        """Hook for subclasses that hold non-buffer state derived from the buffers."""
