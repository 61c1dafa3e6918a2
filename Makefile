# Two commands do everything on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-serial test-fast venv bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/evplanner demo --record --rrd

# Three pytest-xdist workers on 2 cores: many tests wait on processes they started, so a third
# worker fills the cores (docs/benchmarks.md, "The test suite"). The tests that share an
# expensive fixture run on one worker (tests/conftest.py).
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 3 --dist loadgroup

# One worker: slower, for a timing question without the other workers' load.
test-serial: $(STAMP)
	$(BIN)/python -m pytest -q

# The suite without the tests marked slow (each over ~20 s): for quick checks while editing.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/evplanner bench physics
	$(BIN)/evplanner bench render

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
