"""Input checks with messages that say what to pass instead (the Rust side trusts them)."""

from __future__ import annotations

import numpy as np


def array(name: str, a, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """`a` itself when it is a C-contiguous float64 ndarray of `shape`; otherwise a clear error.

    Nothing is converted, so nothing is copied behind the caller's back.
    """
    if not isinstance(a, np.ndarray):
        raise TypeError(
            f"{name} must be a numpy.ndarray, got {type(a).__name__}: "
            f"pass numpy.asarray({name}, dtype=numpy.float64)"
        )
    if a.dtype != np.float64:
        raise TypeError(
            f"{name} has dtype {a.dtype}; tomocal computes in float64: "
            f"pass {name}.astype(numpy.float64)"
        )
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"{name} has shape {a.shape}, expected {tuple(shape)}")
    if not a.flags.c_contiguous:
        raise ValueError(
            f"{name} is not C-contiguous (a transposed or strided view?): "
            f"pass numpy.ascontiguousarray({name})"
        )
    return a


def threads(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"threads = {n!r}: expected an integer >= 0 (0: all cores)")
    return int(n)
