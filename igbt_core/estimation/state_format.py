"""The stored format of online state and screening caches: one ``.npz`` container, no pickles.

Format version 2: an uncompressed ``numpy.savez`` archive read with ``allow_pickle=False``. Its
member ``__header__`` is the UTF-8 JSON header (``format``, ``format_version`` and the scalar
fields); every other member is a plain numeric array named by its field (``cache.y.0``, …).
Version 1 was a pickled dict (``{"version": 1, …}``, the cache nested as pickle bytes); it is still
read — with an unpickler that admits only numpy arrays and builtins — so stored states migrate.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "CACHE_FORMAT",
    "FORMAT_VERSION",
    "STATE_FORMAT",
    "StateFormatError",
    "is_legacy_pickle",
    "load_legacy_pickle",
    "pack",
    "unpack",
]

FORMAT_VERSION = 2
STATE_FORMAT = "igbt-online-state"  # OnlineState (igbt_core.estimation.state)
CACHE_FORMAT = "igbt-screening-cache"  # ScreeningCache on its own
_HEADER = "__header__"
_NUMPY_GLOBALS = {
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
}


class StateFormatError(ValueError):
    """Stored bytes this build cannot read (corrupt, unknown format, a newer version); the message
    says why."""


def pack(kind: str, header: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """``kind`` (the ``format`` name), the JSON-able ``header`` and the numeric ``arrays`` as bytes."""
    head = {"format": kind, "format_version": FORMAT_VERSION, **header}
    text = json.dumps(head, allow_nan=True, sort_keys=True).encode()
    buf = io.BytesIO()
    members: dict[str, Any] = {_HEADER: np.frombuffer(text, dtype=np.uint8), **arrays}
    np.savez(buf, allow_pickle=False, **members)
    return buf.getvalue()


def unpack(data: bytes, kind: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(header, arrays)`` of bytes written by :func:`pack` for ``kind``; raises
    :class:`StateFormatError` for anything else."""
    if not data.startswith(b"PK"):
        raise StateFormatError(f"not a stored {kind} (neither format version 1 nor {FORMAT_VERSION})")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        header = json.loads(bytes(arrays.pop(_HEADER)).decode())
    except (KeyError, OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise StateFormatError(f"unreadable {kind}: {type(exc).__name__}: {exc}") from None
    if not isinstance(header, dict) or header.get("format") != kind:
        found = header.get("format") if isinstance(header, dict) else None
        raise StateFormatError(f"not a stored {kind} (format {found!r})")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise StateFormatError(f"{kind} format version {version!r}; this build reads 1 and {FORMAT_VERSION}")
    return header, arrays


def is_legacy_pickle(data: bytes) -> bool:
    """Format version 1 bytes start with a pickle protocol marker (protocol ≥ 2)."""
    return data[:1] == b"\x80"


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _NUMPY_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a stored state")


def load_legacy_pickle(data: bytes, kind: str) -> dict[str, Any]:
    """The dict of a format-version-1 blob (numpy arrays and builtins only)."""
    try:
        payload = _NumpyOnlyUnpickler(io.BytesIO(data)).load()
    except Exception as exc:  # a truncated or foreign pickle raises almost anything
        raise StateFormatError(f"unreadable {kind} (format version 1): {type(exc).__name__}: {exc}") from None
    if not isinstance(payload, dict) or payload.get("version") != 1:
        found = payload.get("version") if isinstance(payload, dict) else type(payload).__name__
        raise StateFormatError(f"unsupported {kind} version {found!r}")
    return payload
