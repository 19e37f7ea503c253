"""The packages' JIT decorator: numba machine code for the hot steps, with its on-disk cache kept fresh.

Without numba the same code runs as Python; ``QUADSIL_NO_JIT=1`` (or numba's ``NUMBA_DISABLE_JIT=1``) forces that.

numba's on-disk cache (``cache=True``) is keyed on each function's own file only: a jitted function that calls one
in another file keeps stale machine code after that file changes. So a package's cache is dropped whenever any of
its sources changes, or any of quadsil_common's (whose kernels, e.g. ``mavcrc``, the packages call): a digest of
them is kept beside the cache. A package whose kernels call another package's (the lab's compiled closed loop
calls the plant's and the controller's) names those too (``also``).
"""

import hashlib
import os
from pathlib import Path

_COMMON = Path(__file__).resolve().parent


def _drop_stale_cache(pkg: Path, also: tuple[str, ...] = ()) -> None:
    sources = sorted(pkg.rglob("*.py")) + ([] if pkg == _COMMON else sorted(_COMMON.rglob("*.py")))
    for name in also:  # sibling packages whose kernels this one's call
        sources += sorted((_COMMON.parent / name).rglob("*.py"))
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


def jit_for(package_file: str, also: tuple[str, ...] = ()):
    """(jit decorator, HAVE_JIT) for the package that contains ``package_file``; ``also``: the packages (by
    directory name, beside quadsil_common) whose jitted functions this package's kernels call."""
    try:
        if os.environ.get("QUADSIL_NO_JIT"):
            raise ImportError
        from numba import njit
    except ImportError:  # pragma: no cover - exercised only without numba
        return (lambda fn: fn), False
    _drop_stale_cache(Path(package_file).resolve().parent, tuple(also))
    return (lambda fn: njit(cache=True, fastmath=False)(fn)), True
