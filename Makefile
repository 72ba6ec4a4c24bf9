# Two entry points (see README): `make demo` runs the main job, `make test` runs lint, types and tests.
# Both create the virtual environment and install everything on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
export NUMBA_CACHE_DIR ?= $(CURDIR)/.cache/numba
export IGBT_CACHE_DIR ?= $(CURDIR)/.cache/igbt

.PHONY: install test lint demo bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

install: $(VENV)/.installed

lint: install
	$(VENV)/bin/ruff check igbt_core service clients tests
	$(VENV)/bin/mypy igbt_core service clients

test: lint
	$(PY) -m pytest -q

demo: install
	$(VENV)/bin/igbt demo

bench: install
	$(VENV)/bin/igbt bench simulate

clean:
	rm -rf .cache .pytest_cache .mypy_cache .ruff_cache
