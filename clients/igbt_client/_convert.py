"""Trajectories to numpy arrays and pandas DataFrames (both imported only here, only when used)."""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy
    import pandas

__all__ = ["trajectory_arrays", "trajectory_dataframe"]


def _require(module: str, what: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(f"{what} needs {module}, which is not installed: pip install {module}") from None


def _series(trajectories: Mapping[str, Mapping[str, Sequence[float | None]]],
            experiment: str) -> Mapping[str, Sequence[float | None]]:
    try:
        return trajectories[experiment]
    except KeyError:
        have = ", ".join(sorted(trajectories)) or "none"
        raise KeyError(f"no trajectories for experiment {experiment!r} (have: {have})") from None


def trajectory_arrays(trajectories: Mapping[str, Mapping[str, Sequence[float | None]]],
                      experiment: str) -> dict[str, numpy.ndarray]:
    """``{"t": (n,), "<output>": (n,), "<output>_lo": (n,), "<output>_hi": (n,)}`` float64; null → NaN."""
    np = _require("numpy", "trajectory_arrays()")
    return {name: np.array([np.nan if v is None else v for v in values], dtype=float)
            for name, values in _series(trajectories, experiment).items()}


def trajectory_dataframe(trajectories: Mapping[str, Mapping[str, Sequence[float | None]]],
                         experiment: str) -> pandas.DataFrame:
    """One row per time point, indexed by ``t`` (h); one column per output and band."""
    pd = _require("pandas", "to_dataframe()")
    arrays = trajectory_arrays(trajectories, experiment)
    t = arrays.pop("t", None)
    frame = pd.DataFrame(arrays, index=pd.Index(t, name="t") if t is not None else None)
    return frame
