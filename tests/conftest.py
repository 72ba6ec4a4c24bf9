"""Shared test setup: keep numba's and igbt's caches out of the source tree."""

import os
import tempfile
from pathlib import Path

_cache = Path(os.environ.get("IGBT_TEST_CACHE", Path(tempfile.gettempdir()) / "igbt-test-cache"))
os.environ.setdefault("NUMBA_CACHE_DIR", str(_cache / "numba"))
os.environ.setdefault("IGBT_CACHE_DIR", str(_cache / "igbt"))
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(_cache / "hypothesis"))
