# Two commands do everything on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-parallel test-fast venv bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/evplanner demo --record --rrd

# One worker: on 2 cores, two workers (test-parallel) take 456-586 s instead of ~800 s, but each of
# three runs on 2026-12-24 had one process-level test fail on timing under the other worker's load.
test: $(STAMP)
	$(BIN)/python -m pytest -q

# Two workers (pytest-xdist); the tests that share an expensive fixture run on one (tests/conftest.py).
test-parallel: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# The suite without the tests marked slow (each over ~20 s): for quick checks while editing.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/evplanner bench physics
	$(BIN)/evplanner bench render

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
