# `make demo` and `make test` create .venv on first use and install the project into it.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test test-fast test-loop lint clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[all]'
	@touch $(STAMP)

# Exit 9 (RIG_OVERLOADED) alone does not fail `make demo`: it says the host was too busy
# for the realtime rig (warned on stderr), not that the rig misbehaved (docs/running.md).
demo: $(STAMP)
	$(BIN)/duallane demo --mode realtime || test $$? -eq 9

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q

# The unit tests only (tests/conftest.py tells them apart): no processes, sessions or slow
# campaigns.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "unit and not slow"

# The realtime, process and namespace tests N times in a row, the pass count per test
# (tests/loop.py; docs/running.md "Flaky tests").
N ?= 20
test-loop: $(STAMP)
	$(BIN)/python tests/loop.py --runs $(N)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) build *.egg-info runs
