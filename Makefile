# Two entry points for a fresh machine: `make run` (the main job) and `make test`.
# Each creates the virtual environment it needs on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/exolab personalize --out runs/personalize

# JAX's persistent compilation cache lets the two pytest workers and the notebook kernels reuse each
# other's compiled programs (a fresh clone starts with an empty cache); --dist loadscope keeps a test file
# on one worker, so its module fixtures (a simulated dataset, a trained run) are built once, not per worker;
# the suite is compile-bound, so XLA:CPU compiles it without its backend optimisations (a test of the grid
# MAML took 125 s with them and 43 s without: the same programs, compiled faster and run slower; `make run`
# and the benchmarks keep the optimised compiler)
test: $(STAMP)
	$(BIN)/ruff check .
	JAX_COMPILATION_CACHE_DIR=$(CURDIR)/.pytest_cache/jax JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=2 \
	XLA_FLAGS="--xla_backend_optimization_level=0 $$XLA_FLAGS" \
		$(BIN)/python -m pytest -n 2 --dist loadscope --durations=25

bench: $(STAMP)
	$(BIN)/python benchmarks/sim_throughput.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
