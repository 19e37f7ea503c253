# quick start: `make demo`, `make test`; both set up .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup demo test test-fast test-loaded coverage mutation bench lint paper clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m quadsil.jit_warm
	$(BIN)/quadsil demo

# jit_warm: compile the numba kernels once (a fresh clone's first processes would otherwise compile at start-up)
# TEST_WORKERS=auto (or N) runs on several cores with pytest-xdist (a module stays on one worker, so its vehicles
# are shared); 0, the default, runs in one process: on a 2-core machine two vehicles at once disturb the wall-clock
# tests more than the parallelism saves (measured: 20 min with -n 2 against 15.5 serially, 3 timing failures)
TEST_WORKERS ?= 0
test: $(STAMP)
	$(BIN)/python -m quadsil.jit_warm
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

# make test with HOG busy processes beside it (default 1; tests/hog.py stops them by pid): a lockstep flight
# must not depend on the machine's load
HOG ?= 1
test-loaded: $(STAMP)
	$(BIN)/python -m quadsil.jit_warm
	$(BIN)/python tests/hog.py $(HOG) -- $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

# the in-process tests only (no simulator/autopilot/router processes: the `slow` marker), for a quick edit loop
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) -m "not slow"

# line and branch coverage per package, the processes the tests start included (pyproject's [tool.coverage])
# numba-compiled kernels are machine code that coverage.py cannot trace: their oracle tests run a second time with
# QUADSIL_NO_JIT=1, so the kernels' Python source (the same code) is traced; the two passes' data are combined
KERNEL_TESTS := $(addprefix tests/test_,$(addsuffix .py,plant_dynamics plant_disturbance plant_ground plant_scenario \
	control_allocation control_attitude_ref control_td control_motor control_pid control_smc control_se3 \
	control_backstepping control_controller estimator sim_sensors sim_frames sim_imu sim_hil sim_truth sil_fastmav \
	lumped_truth))
coverage: $(STAMP)
	$(BIN)/python -m quadsil.jit_warm
	rm -rf out/coverage && mkdir -p out/coverage
	$(BIN)/python -m coverage run -m pytest -q $(PYTEST_ARGS); echo $$? > out/coverage/suite.rc
	QUADSIL_NO_JIT=1 $(BIN)/python -m coverage run -m pytest -q -p no:cacheprovider -m "not slow" $(KERNEL_TESTS); \
		echo $$? > out/coverage/kernels.rc
	$(BIN)/python -m coverage combine -q
	$(BIN)/python -m benchmarks.coverage_report
	@# the figures are printed whatever the tests did; a failing test still fails the target
	@test "$$(cat out/coverage/suite.rc)" = 0 && test "$$(cat out/coverage/kernels.rc)" = 0 || \
		{ echo "make coverage: a test failed (out/coverage/*.rc); the figures above include the failing run"; exit 1; }

# the pure cores' mutation score (mutmut, pyproject's [tool.mutmut]) on a seeded sample of mutants per module
mutation: $(STAMP)
	$(BIN)/python -m benchmarks.mutation $(MUTATION_ARGS)

bench: $(STAMP)
	$(BIN)/python -m quadsil.jit_warm
	$(BIN)/python -m benchmarks

paper: $(STAMP)
	$(BIN)/quadsil paper

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info out mutants
