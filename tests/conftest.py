"""Shared test setup: keep numba's and igbt's caches out of the source tree."""

import os
import tempfile
from pathlib import Path

_cache = Path(os.environ.get("IGBT_TEST_CACHE", Path(tempfile.gettempdir()) / "igbt-test-cache"))
os.environ.setdefault("NUMBA_CACHE_DIR", str(_cache / "numba"))
os.environ.setdefault("IGBT_CACHE_DIR", str(_cache / "igbt"))
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(_cache / "hypothesis"))

# Test tiers: `make test` runs everything; `make test-fast` (the inner loop) skips what is marked
# `slow` — a test marks itself with @pytest.mark.slow, and whole files that start servers, browsers
# or run the paper's study are marked here.
_SLOW_FILES = (
    "tests/e2e/",
    "tests/dashboard/test_dashboard_browser.py",
    "tests/core/test_reproduce.py",
    "tests/core/test_improve.py",
    "tests/service/test_fuzz_openapi.py",
    "tests/service/test_concurrency.py",
)


def pytest_collection_modifyitems(config, items):
    import pytest

    root = Path(str(config.rootpath))
    for item in items:
        rel = Path(str(item.path)).relative_to(root).as_posix()
        if rel.startswith(_SLOW_FILES):
            item.add_marker(pytest.mark.slow)
