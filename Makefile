# shieldgym: `make demo` and `make test` work from a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.dev-installed

.PHONY: venv dev test test-slow demo docs lint bench clean proofs

# The runtime venv (what `make demo` needs); `make dev` adds the test and lint tools (pyproject's dev extras).
venv: $(STAMP)
dev: $(DEV_STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	# The CPU build of torch first, from PyTorch's CPU wheel index (the plain index's torch is the multi-GB
	# CUDA build); the plain index only when that one cannot be reached.
	$(BIN)/python -m pip install --index-url https://download.pytorch.org/whl/cpu --timeout 5 --retries 0 \
		"torch==2.13.0" || $(BIN)/python -m pip install "torch==2.13.0"
	$(BIN)/python -m pip install -e .
	touch $(STAMP)

$(DEV_STAMP): $(STAMP)
	$(BIN)/python -m pip install -e ".[dev]"
	touch $(DEV_STAMP)

# Numba keys the cache of a compiled function on its own source file only: a change to a compiled
# function it calls from another module would leave it stale. Drop the caches when a source changed.
NUMBA_STAMP := $(VENV)/.numba-sources
SOURCES := $(shell find safe_envs shields training -name '*.py')

$(NUMBA_STAMP): $(SOURCES) | $(STAMP)
	find safe_envs shields training \( -name '*.nbi' -o -name '*.nbc' \) -delete
	touch $(NUMBA_STAMP)

# The suite on the machine's cores (pytest-xdist; at most 4 workers, each imports torch and compiles the
# kernels it needs): 2 cores take about 0.7x the time of one process.
test: dev $(NUMBA_STAMP)
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4 -m "not slow"

# The slow tests (marked `slow`: training, verifying, stepping every plant and every shield kind, proving cells
# again; a test that compiles the stages of several shields is slow too); CI runs them after `make test`.
test-slow: dev $(NUMBA_STAMP)
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4 -m slow

demo: venv $(NUMBA_STAMP)
	$(BIN)/shieldgym reproduce

# The documentation site (Sphinx, furo, myst-parser, napoleon: Gymnasium's stack), warnings as errors.
DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): pyproject.toml | $(DEV_STAMP)
	$(BIN)/python -m pip install "sphinx>=7" furo "myst-parser>=2"
	touch $(DOCS_STAMP)

# Then the checks of the built site (tests/test_site.py: quickstart, gallery, headings, references), required here.
docs: dev $(DOCS_STAMP)
	$(BIN)/python -m sphinx -W --keep-going -b html docs docs/_build/html
	SHIELDGYM_REQUIRE_SITE=1 $(BIN)/python -m pytest -q -p no:cacheprovider tests/test_site.py

# Style, the import floors (import-linter's contracts in pyproject.toml) and the types.
lint: dev
	$(BIN)/ruff check safe_envs shields training tests benchmarks
	$(BIN)/ruff format --check safe_envs shields training tests benchmarks
	$(BIN)/lint-imports
	$(BIN)/mypy

bench: venv
	$(BIN)/python benchmarks/env_step.py
	$(BIN)/python benchmarks/shield_overhead.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis

# Regenerate the backup shield's stored proofs (shields/data/proved_cells.npz: shields.proved_set), a few minutes.
proofs: venv $(NUMBA_STAMP)
	$(BIN)/python -c "from shields.backup import regenerate_proofs; regenerate_proofs()"
