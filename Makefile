# assured-marl: `make figures` and `make test` are all the set-up a fresh machine needs.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
NOTEBOOKS := $(wildcard notebooks/*.ipynb)
EXECUTED := $(patsubst notebooks/%.ipynb,build/notebooks/%.ipynb,$(NOTEBOOKS))
# make -j2 starts its goals in order: the two longest notebooks first, so that the short ones
# fill in beside them instead of leaving 05 to run alone at the end
LONGEST := $(filter build/notebooks/05_% build/notebooks/03_%,$(EXECUTED))
FIGURE_ORDER := $(sort $(LONGEST)) $(filter-out $(LONGEST),$(EXECUTED))
export MPLBACKEND := Agg
export PYTHONHASHSEED := 0

.DEFAULT_GOAL := help
.PHONY: help setup test test-slow figures lab bench mutants clean

help: ## list the targets
	@awk -F ':.*## ' '/^[a-z%\/._-]+:.*## / {printf "  %-8s %s\n", $$1, $$2}' $(MAKEFILE_LIST)

setup: $(STAMP) ## create .venv (Python 3.11) and install the project with all extras

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), f"Python 3.11 needed, found {sys.version.split()[0]}"'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[all]'
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $@

test: $(STAMP) ## lint, check formatting, and run the fast tests (everything but the tests marked slow), one process per core
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -m "not slow" -n auto

test-slow: $(STAMP) ## the slow tests: every notebook with quick=True, the scale path, sweeps on Dask, one process per core
	$(BIN)/python -m pytest -m slow -n auto --dist worksteal

figures: $(STAMP) ## run every notebook with the paper's parameters (two at a time) and write figures/
	@$(MAKE) --no-print-directory -j2 $(FIGURE_ORDER)

# one line per notebook with its time; the executed copy lands in build/notebooks/ only if it ran whole
build/notebooks/%.ipynb: notebooks/%.ipynb $(STAMP) $(shell find lib/assured_marl -name '*.py') $(wildcard data/*.yaml) $(wildcard benchmarks/measured/*.csv)
	@$(BIN)/python -m assured_marl.run_notebook $< -p figures_dir figures

lab: $(STAMP) ## open JupyterLab in notebooks/
	$(BIN)/jupyter lab --notebook-dir=notebooks

mutants: $(STAMP) ## mutation testing (mutmut) of the code the guarantees rest on; prints the score per module
	$(BIN)/python tests/mutation/run_mutants.py

bench: $(STAMP) ## benchmarks: stage 2 against Storm's multi, scaling, learning steps/s
	$(BIN)/python benchmarks/run.py

clean: ## remove build outputs (not the committed figures)
	rm -rf build .pytest_cache .hypothesis
