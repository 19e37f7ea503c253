"""Optional numba JIT: the hot control step compiles to machine code; without numba the same code runs as Python.

``QUADSIL_NO_JIT=1`` (or numba's ``NUMBA_DISABLE_JIT=1``) runs everything as plain Python, for debugging.

numba's on-disk cache (``cache=True``) is keyed on each function's own file only: a jitted function that calls one
in another file keeps the stale machine code after that file changes. So the cache of this package is dropped
whenever any of its sources changes (a digest of them is kept beside the cache).
"""

import hashlib
import os
from pathlib import Path

_PKG = Path(__file__).resolve().parent


def _drop_stale_cache(pkg: Path) -> None:
    sources = sorted(pkg.rglob("*.py"))
    digest = hashlib.sha1(b"".join(p.read_bytes() for p in sources)).hexdigest()
    stamp = pkg / "__pycache__" / "numba-sources.sha1"
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        for cached in list(pkg.rglob("*.nbi")) + list(pkg.rglob("*.nbc")):
            cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # read-only install: numba falls back to its own cache checks
        pass


try:
    if os.environ.get("QUADSIL_NO_JIT"):
        raise ImportError
    from numba import njit as _njit

    _drop_stale_cache(_PKG)

    def jit(fn):
        return _njit(cache=True, fastmath=False)(fn)

    HAVE_JIT = True
except ImportError:  # pragma: no cover - exercised only without numba

    def jit(fn):
        return fn

    HAVE_JIT = False
