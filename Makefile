# Two entry points for a fresh machine: `make run` (the main job) and `make test`.
# Each creates the virtual environment it needs on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run test lint bench gallery clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/exolab personalize --out runs/personalize

# ruff, then the layering contracts of pyproject.toml ([tool.importlinter]: mjx_models → tasks → learners,
# bridge on numpy + pyserial, nothing imports exolab)
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache --no-logo

# JAX's persistent compilation cache lets the two pytest workers and the notebook kernels reuse each
# other's compiled programs (a fresh clone starts with an empty cache); --dist loadscope keeps a test file
# on one worker, so its module fixtures (a simulated dataset, a trained run) are built once, not per worker
test: lint
	JAX_COMPILATION_CACHE_DIR=$(CURDIR)/.pytest_cache/jax JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=2 \
		$(BIN)/python -m pytest -n 2 --dist loadscope --durations=25

bench: $(STAMP)
	$(BIN)/python benchmarks/sim_throughput.py

# docs/gallery.md from the figures in results/ (captions and commands in docs/gallery.py)
gallery: $(STAMP)
	$(BIN)/python docs/gallery.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
