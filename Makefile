# The two quick-start commands: `make demo` (the main job) and `make test`.
# Both create or refresh the local virtual environment first.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

LOCK   := constraints.txt

.PHONY: venv test test-fast demo bench lint clean lock

venv: $(STAMP)

# Installs exactly the versions in $(LOCK), the set CI passed with.
# setup.py builds the C kernels (legbots_core/sim/*.c, legbots_core/geometry/*.c) into
# the source tree; a changed kernel reinstalls.
$(STAMP): pyproject.toml setup.py $(LOCK) $(wildcard legbots_core/sim/*.c legbots_core/geometry/*.c)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c $(LOCK) pip
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e '.[dev]'
	touch $(STAMP)

# Re-resolves pyproject.toml's ranges in a throw-away venv and writes the result to
# $(LOCK). Run it on purpose (a new dependency, an upgrade), then run make test.
lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install --quiet --upgrade pip
	.lock-venv/bin/python -m pip install --quiet -e '.[dev]'
	{ echo "# The exact dependency set CI passed with; make installs from it (pip -c)."; \
	  echo "# Regenerate deliberately with 'make lock' (pyproject.toml's ranges resolved afresh, then pip freeze)."; \
	  .lock-venv/bin/python -m pip freeze --all --exclude-editable | grep -iv '^legbots'; } > $(LOCK)
	rm -rf .lock-venv

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy legbots_core components store services
	$(BIN)/lint-imports

# Two pytest workers: the Ray, CLI and other end-to-end tests one after another on one
# of them, the rest beside them on the other (tests/conftest.py, SERIAL_GROUP).
test: lint
	$(BIN)/pytest -q -n 2 --dist loadgroup

# The inner loop: ruff, then the tests that need no local Ray and are not end-to-end
# (-m "not slow and not ray"), stopping at the first failure. `make test` runs them all.
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q -x -m "not slow and not ray"

demo: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/legbots submit experiments/quickstart.toml

bench: $(STAMP)
	$(BIN)/python -m tests.benchmarks --out bench-results

clean:
	rm -rf $(VENV) .lock-venv .pytest_cache .mypy_cache .ruff_cache .hypothesis bench-results
