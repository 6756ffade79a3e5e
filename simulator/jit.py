"""Compiles the physics kernels with numba when it is installed; the same functions run as plain Python otherwise."""

from __future__ import annotations

import os

try:  # pragma: no cover - exercised by whichever path is installed
    if os.environ.get("VTAV_NO_JIT"):
        raise ImportError
    import numba

    def njit(fn):
        return numba.njit(cache=True, nogil=True)(fn)

    JIT = True
except ImportError:  # pragma: no cover

    def njit(fn):
        return fn

    JIT = False
