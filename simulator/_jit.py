"""Optional numba JIT: the hot control step compiles to machine code; without numba the same code runs as Python.

``QUADSIL_NO_JIT=1`` (or numba's ``NUMBA_DISABLE_JIT=1``) runs everything as plain Python, for debugging.
"""

import os

try:
    if os.environ.get("QUADSIL_NO_JIT"):
        raise ImportError
    from numba import njit as _njit

    def jit(fn):
        return _njit(cache=True, fastmath=False)(fn)

    HAVE_JIT = True
except ImportError:  # pragma: no cover - exercised only without numba

    def jit(fn):
        return fn

    HAVE_JIT = False
