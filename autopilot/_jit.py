"""This package's JIT decorator (quadsil_common.jit: numba with a plain-Python fallback, stale caches dropped)."""

from quadsil_common.jit import jit_for

jit, HAVE_JIT = jit_for(__file__)
