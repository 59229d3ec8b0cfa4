"""Arrays packed side by side in a few large buffers: the working set of the native controller step.

A native controller step (:mod:`ltvmpc.native_step`) reads and writes about ninety small arrays: index maps,
stage data, the solver's workspace, the plan's buffers. Allocated one by one, NumPy places each wherever the
allocator has room, between other Python objects, so together they span several times as many memory pages
as their size needs (``python -m solvers_bench speed`` reports the fast path's ``working_set``). A step that
starts with cold caches, as a control loop's step does after the loop ran other work, then pays a TLB miss
and a separate memory access for each of those pages, where consecutive lines would come in one hardware
prefetch stream. :class:`Arena` hands the arrays out from consecutive memory instead.

An arena's arrays are ordinary NumPy arrays (views of its buffers, which they keep alive; their addresses
never change), so the rest of the code treats them as any other array.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

#: every array starts at a multiple of this many bytes from its buffer's start (NumPy aligns float64 data
#: to 16 bytes too)
ALIGN = 16


class Arena:
    """Bump allocator of C-contiguous NumPy arrays in buffers of ``chunk`` bytes (default 128 KiB; a new
    buffer when the current one is full, and one of its own for an array larger than ``chunk``). Nothing is
    freed: the buffers live as long as the arrays handed out from them."""

    def __init__(self, chunk: int = 1 << 17) -> None:
        if int(chunk) < ALIGN:
            from .exceptions import ConfigurationError
            raise ConfigurationError(f"Arena: chunk must be at least {ALIGN} bytes, got {chunk!r}")
        self.chunk = int(chunk)
        #: the buffers (uint8 arrays) handed out from so far, oldest first
        self.buffers: list[np.ndarray] = []
        self._used = 0
        #: bytes handed out, not counting alignment padding
        self.nbytes = 0

    def empty(self, shape: Any, dtype: DTypeLike = np.float64) -> np.ndarray:
        """An uninitialised C-contiguous array of ``shape`` (an int or a tuple) and ``dtype`` in the arena."""
        dt = np.dtype(dtype)
        dims = (int(shape),) if np.ndim(shape) == 0 else tuple(int(s) for s in shape)
        n = int(np.prod(dims, dtype=np.int64)) * dt.itemsize
        start = -(-self._used // ALIGN) * ALIGN
        if not self.buffers or start + n > self.buffers[-1].size:
            self.buffers.append(np.empty(max(self.chunk, n), np.uint8))
            start = 0
        self._used = start + n
        self.nbytes += n
        return self.buffers[-1][start:start + n].view(dt).reshape(dims)

    def zeros(self, shape: Any, dtype: DTypeLike = np.float64) -> np.ndarray:
        """:meth:`empty`, filled with zeros."""
        a = self.empty(shape, dtype)
        a.fill(0)
        return a

    def array(self, a: ArrayLike, dtype: DTypeLike | None = None) -> np.ndarray:
        """A copy of ``a`` (converted to ``dtype`` when given) in the arena, of the same shape."""
        src = np.asarray(a, dtype=dtype)
        out = self.empty(src.shape, src.dtype)
        out[...] = src
        return out

    def owns(self, a: np.ndarray) -> bool:
        """True when the memory of array ``a`` lies in one of the arena's buffers."""
        lo = a.ctypes.data
        hi = lo + a.nbytes
        return any(b.ctypes.data <= lo and hi <= b.ctypes.data + b.size for b in self.buffers)
