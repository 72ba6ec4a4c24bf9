"""The dataset format on disk: ``experiments.json`` + ``measurements.csv`` (long format).

``experiments.json`` is a JSON list of experiment bodies exactly as ``POST /experiments`` takes
them (``id``, ``role``, ``initial_state``, ``inputs`` (pieces or feed profiles), ``constants``,
``t_end``, optionally ``t_out`` and ``withdrawals``). ``measurements.csv`` has the header
``experiment_id,time,output,value[,sigma]``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from igbt_core.errors import DatasetError, ExperimentError
from igbt_core.estimation.problem import Measurement
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.feeds import normalise_inputs

__all__ = ["Dataset", "load_dataset", "save_dataset", "case_study_dataset", "experiment_from_body"]

MAX_ROWS = 1_000_000


@dataclass(frozen=True)
class Dataset:
    experiments: tuple[Experiment, ...]
    measurements: tuple[Measurement, ...]

    def experiment_bodies(self) -> list[dict[str, Any]]:
        out = []
        for e in self.experiments:
            body = e.to_json()
            body.pop("t0", None)
            if not body["t_out"]:
                body.pop("t_out")
            out.append(body)
        return out


def experiment_from_body(body: dict[str, Any], where: str = "experiments[0]") -> Experiment:
    """An ``Experiment`` from a ``POST /experiments`` body; errors name the field."""
    if not isinstance(body, dict):
        raise ExperimentError("must be an object", field=where)
    allowed = {"id", "role", "initial_state", "inputs", "constants", "t_end", "t_out", "t0", "description",
               "withdrawals", "group"}
    extra = set(body) - allowed
    if extra:
        raise ExperimentError("unknown field", field=f"{where}.{sorted(extra)[0]}")
    for req in ("id", "initial_state", "t_end"):
        if req not in body:
            raise ExperimentError("required", field=f"{where}.{req}")
    try:
        return Experiment(
            id=str(body["id"]),
            group=body.get("group"),
            role=body.get("role", "fit"),
            initial_state={k: float(v) for k, v in body["initial_state"].items()},
            inputs=normalise_inputs(body.get("inputs", {})),
            constants={k: float(v) for k, v in body.get("constants", {}).items()},
            t_end=float(body["t_end"]),
            t_out=tuple(float(t) for t in body.get("t_out", ())),
            t0=float(body.get("t0", 0.0)),
            withdrawals=body.get("withdrawals", ()),
        )
    except ExperimentError as exc:
        raise exc.with_field(f"{where}.{exc.field}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise ExperimentError(f"malformed experiment ({exc})", field=where) from None


def load_dataset(directory: str | Path) -> Dataset:
    """Read a dataset directory; a :class:`~igbt_core.errors.DatasetError` (or ``ExperimentError``)
    names the file and line at fault in ``field``."""
    root = Path(directory)
    try:
        bodies = json.loads((root / "experiments.json").read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{root / 'experiments.json'} not found") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"invalid JSON ({exc.msg}, line {exc.lineno})", field="experiments.json") from None
    if not isinstance(bodies, list):
        raise DatasetError("must be a JSON list of experiment bodies", field="experiments.json")
    exps = tuple(experiment_from_body(b, f"experiments[{i}]") for i, b in enumerate(bodies))
    ids = {e.id for e in exps}
    meas: list[Measurement] = []
    path = root / "measurements.csv"
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        need = {"experiment_id", "time", "output", "value"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise DatasetError(f"header must contain {sorted(need)}", field="measurements.csv")
        for row_no, row in enumerate(reader, start=2):
            if row_no > MAX_ROWS:
                raise DatasetError(f"more than {MAX_ROWS} rows", field="measurements.csv")
            where = f"measurements.csv line {row_no}"
            if row["experiment_id"] not in ids:
                raise DatasetError(f"unknown experiment {row['experiment_id']!r}", field=where)
            try:
                t, v = float(row["time"]), float(row["value"])
                s = float(row["sigma"]) if row.get("sigma") not in (None, "") else None
            except ValueError:
                raise DatasetError("time, value and sigma must be numbers", field=where) from None
            if not (math.isfinite(t) and math.isfinite(v)) or (s is not None and not (math.isfinite(s) and s > 0)):
                raise DatasetError("non-finite value or non-positive sigma", field=where)
            meas.append(Measurement(row["experiment_id"], t, row["output"], v, s))
    return Dataset(exps, tuple(meas))


def save_dataset(directory: str | Path, experiments: Sequence[Experiment], measurements: Sequence[Measurement]) -> Path:
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    ds = Dataset(tuple(experiments), tuple(measurements))
    (root / "experiments.json").write_text(json.dumps(ds.experiment_bodies(), indent=1) + "\n")
    with (root / "measurements.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        with_sigma = any(m.sigma is not None for m in measurements)
        w.writerow(["experiment_id", "time", "output", "value"] + (["sigma"] if with_sigma else []))
        for m in sorted(measurements, key=lambda m: (m.experiment_id, m.t, m.output)):
            row = [m.experiment_id, repr(m.t), m.output, repr(m.value)]
            if with_sigma:
                row.append("" if m.sigma is None else repr(m.sigma))
            w.writerow(row)
    return root


def case_study_dataset(kind: str = "noisy") -> Dataset:
    """The pinned case study (AV1, AV2 fit; CV validate) in the dataset format."""
    from igbt_core.estimation.problem import measurements_from_tables
    from igbt_core.study import casestudy as cs

    exps = tuple(e.with_t_out(()) for e in cs.experiments())
    return Dataset(exps, tuple(measurements_from_tables(cs.load_data(kind))))
