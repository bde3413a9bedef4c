# dspolicy developer targets.  Only python3 is needed on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-fast bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,robot,cluster]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/dspolicy demo

test: setup
	$(BIN)/python -m pytest -q

# the edit-test loop: everything but the tests marked slow (under 2 minutes on 2 cores)
test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/python -m pip install --quiet -e '.[test,robot,cluster,bench]'
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) runs .pytest_cache
