# The two commands of the README: `make demo` (main job) and `make test` (tests).
# Either one creates .venv from uv.lock when it is missing or stale.
VENV    := .venv
PYTHON  := $(VENV)/bin/python
STAMP   := $(VENV)/.ndp-il-installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export HF_HUB_OFFLINE ?= 1

.PHONY: env demo test test-fast lint bench clean

env: $(STAMP)

$(STAMP): pyproject.toml uv.lock tools/bootstrap_env.sh ndp_il/lerobot/distribution/pyproject.toml
	tools/bootstrap_env.sh

demo: $(STAMP)
	$(VENV)/bin/ndp-il demo --out outputs/demo --overwrite

# the whole suite (CI) on TEST_JOBS processes (pytest-xdist; whole files per process, so a
# file's fixtures are built once), each with one OpenMP/torch thread so that the processes do
# not oversubscribe the cores
TEST_JOBS ?= 2
test: $(STAMP)
	$(VENV)/bin/ruff check ndp_il tests tools
	OMP_NUM_THREADS=1 $(PYTHON) -m pytest -q -n $(TEST_JOBS) --dist loadfile --durations=15

# the one-minute tier: every module's logic, without the tests marked slow (training runs,
# subprocess CLIs, whole-episode rollouts, the notebook), on TEST_JOBS processes as `make
# test`; `make test` (CI) runs them all
test-fast: $(STAMP)
	$(VENV)/bin/ruff check ndp_il tests tools
	OMP_NUM_THREADS=1 $(PYTHON) -m pytest -q -m "not slow" -n $(TEST_JOBS) --dist load \
		--durations=10

bench: $(STAMP)
	$(PYTHON) tools/bench_dmp.py

clean:
	rm -rf outputs .pytest_cache .ruff_cache
