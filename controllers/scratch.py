"""Scratch tensors kept between calls of a hot loop (the controller's 10 Hz step).

PyTorch's CPU allocator has no cache: a tensor of a few hundred kB and up comes from ``mmap``
or a freshly grown heap, and its pages fault in on first touch.  At K = 5000, T = 40 one
(T, K) float tensor is 0.8 MB, and the faults of a freshly allocated one cost about as much
as the arithmetic done on it (docs/PERFORMANCE.md).  Code that runs every control step
therefore writes its large intermediates into buffers held here.  A buffer is handed out
again on the next call with the same name, shape, device and dtype, so nothing taken from
here may be returned to a caller or kept past the call.
"""
from __future__ import annotations

import torch


class ScratchBuffers:
    """Named, reusable ``torch.empty`` buffers (contents undefined on every :meth:`get`)."""

    def __init__(self) -> None:
        self._buffers: dict[str, torch.Tensor] = {}

    def get(self, name: str, shape: tuple[int, ...], device: torch.device | str,
            dtype: torch.dtype) -> torch.Tensor:
        buf = self._buffers.get(name)
        if buf is None or buf.shape != tuple(shape) or buf.device != torch.device(device) or buf.dtype != dtype:
            buf = torch.empty(shape, device=device, dtype=dtype)
            self._buffers[name] = buf
        return buf

    def clear(self) -> None:
        """Drop every buffer (frees the memory)."""
        self._buffers.clear()
