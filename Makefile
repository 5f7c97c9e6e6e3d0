# Quick start: `make run` and `make test` on a fresh clone. Both create .venv when missing.
# `make run` installs what a run needs: the core, [plots] and [viewer] (60 packages, 1.6 GB,
# most of it Pinocchio's and CasADi's libraries); `make test` adds [dev] and [docs] (the
# linters, pytest, Sphinx, MuJoCo, Dask: 126 packages, 1.9 GB).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
RUN_STAMP := $(VENV)/.ilc-pin-run
STAMP := $(VENV)/.ilc-pin-dev

.PHONY: run test lint docs bench numbers clean chromium tcc g++

$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[plots,viewer]'
	touch $(RUN_STAMP)

$(STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,docs]'
	touch $(STAMP)

run: $(RUN_STAMP)
	$(BIN)/ilc-pin run

# The README's and the guides' numbers and figure of `make run`, from a fresh run
# (tests/test_docs_numbers.py fails when they differ from one).
numbers: $(RUN_STAMP)
	$(BIN)/python docs/regenerate.py

lint: $(STAMP)
	$(BIN)/ruff check ilc_pin tests bench examples docs/regenerate.py
	$(BIN)/mypy ilc_pin

# The viewer tests render in Debian's headless Chromium; the tests compile the large generated
# C files of 5-7 joint arms with Debian's Tiny C Compiler (tests/conftest.py says why); the C
# export's C++ example is built with g++ (tests/test_c_export.py). Each is installed when missing.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_GET := $(SUDO) apt-get install -y --no-install-recommends
chromium tcc g++:
	@command -v $@ >/dev/null || { $(APT_GET) $@ || { $(SUDO) apt-get update && $(APT_GET) $@; }; }

# The user guide and the API reference, in docs/_build/html (index.html). -E rereads every
# page so that no warning hides in a cached one; with -n -W any warning, an unresolved
# cross-reference included, fails the build.
docs: $(STAMP)
	$(BIN)/sphinx-build -E -n -W --keep-going -q -b html docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

# Bytecode is written (to __pycache__, which git ignores) even where PYTHONDONTWRITEBYTECODE
# is set, as on this machine: the suite starts about a hundred Python processes, each of which
# would compile ilc-pin's sources again (0.15 s), and each pytest worker would rewrite the
# asserts of every test module. (A PYTHONPYCACHEPREFIX would also hide the installed packages'
# bytecode from Python, which then compiles NumPy, SciPy and matplotlib anew.)
# The linters and the docs build (one core each, about 15 s and 30 s) run side by side.
test: $(STAMP) chromium tcc g++
	$(MAKE) --no-print-directory -j2 --output-sync=target lint docs
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -q -n auto --dist worksteal

bench: $(STAMP)
	$(BIN)/python bench/bench_regressors.py
	$(BIN)/python bench/bench_controller.py
	$(BIN)/python bench/bench_realtime.py
	$(BIN)/python bench/bench_paper_cases.py
	$(BIN)/python bench/bench_ideal.py
	$(BIN)/python bench/bench_predictions.py
	$(BIN)/python bench/bench_run.py
	$(BIN)/python bench/bench_blas.py
	$(BIN)/python bench/bench_arms.py
	$(BIN)/python bench/bench_mujoco.py
	$(BIN)/python bench/bench_impedance.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache docs/_build
	find ilc_pin tests bench examples -name __pycache__ -type d -prune -exec rm -rf {} +
