# Two entry points (see README): `make demo` runs the main job, `make test` runs lint, types and tests.
# Both create the virtual environment and install everything on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
export NUMBA_CACHE_DIR ?= $(CURDIR)/.cache/numba
export IGBT_CACHE_DIR ?= $(CURDIR)/.cache/igbt

.PHONY: install test test-fast lint demo bench clean browser

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

install: $(VENV)/.installed

# Debian's Chromium for the dashboard's browser tests (never a downloaded browser); without it
# (not root, no apt) those tests skip with that reason — except under CI, where they fail.
browser:
	@command -v chromium >/dev/null || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	  && apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } \
	  || echo "chromium is not installed: the dashboard's browser tests will skip"

lint: install
	$(VENV)/bin/ruff check igbt_core service clients tests
	$(VENV)/bin/mypy igbt_core service clients
	$(VENV)/bin/lint-imports --no-cache

test: lint browser
	$(PY) -m pytest -q -n auto --dist loadfile

# the inner loop: lint, then every test not marked slow (see tests/conftest.py)
test-fast: lint
	$(PY) -m pytest -q -m "not slow"

demo: install
	$(VENV)/bin/igbt demo

bench: install
	$(VENV)/bin/igbt bench simulate

clean:
	rm -rf .cache .pytest_cache .mypy_cache .ruff_cache
