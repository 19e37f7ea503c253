"""This package's JIT decorator: the compiled closed loop calls the simulator's and the autopilot's kernels, so its
cache is dropped when their sources change too (quadsil_common.jit)."""

from quadsil_common.jit import jit_for

jit, HAVE_JIT = jit_for(__file__, also=("autopilot", "simulator"))
