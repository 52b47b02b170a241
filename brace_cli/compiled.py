"""The few loops that numpy cannot write without a values array per element, compiled with numba.

Each is a plain module-level function, also callable uncompiled, next to the numpy code that
computes the same values (tests compare the two); ``jit`` compiles it on first use, so numba
(~0.3 s to import) is loaded only by the processes that assemble exact Hessians, and caches the
machine code beside the module (``__pycache__``) for the next process. Why a compiled loop at
all: docs/solver.md ("Compiled loops").
"""

import numpy as np

_COMPILED = {}


def jit(fn):
    """``numba.njit(cache=True, nogil=True)`` of ``fn``, compiled on the first call of this."""
    key = (fn.__module__, fn.__qualname__)
    if key not in _COMPILED:
        import numba
        _COMPILED[key] = numba.njit(cache=True, nogil=True)(fn)
    return _COMPILED[key]


def check_targets(acc, flat, shape):
    """The compiled loops index without bounds checks: refuse a target array of the wrong shape
    or type before one runs (each loop checks every target against the buffer's length)."""
    if flat.shape != shape or flat.dtype != np.int64 or acc.dtype != np.float64 or acc.ndim != 1:
        raise ValueError(f"scatter targets: expected flat int64 {shape} into a 1-D float64 buffer, "
                         f"got {flat.dtype} {flat.shape} into {acc.dtype} {acc.shape}")
