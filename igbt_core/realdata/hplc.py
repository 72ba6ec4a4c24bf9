"""The HPLC worked example (issue 17): one lignocellulosic-hydrolysate fermentation of ``dtuprosys``.

``dtuprosys`` (MIT, DTU PROSYS) ships ``chemometrics/datasets/data/fermentation_hplc.csv``: 34
HPLC samples over 0–34 h of glucose, xylose, acetic acid, ethanol and furfural (g/L) of one
batch fermentation. Glucose is used first (gone at 18 h), then xylose; biomass is not measured.
:func:`write_example` turns it into an igbt dataset:

* one batch experiment ``hplc`` at constant volume (concentration states, no inputs); its initial
  state is the first sample, and the latent biomass ``X`` is *relative*: its unit is the initial
  biomass concentration, ``X(0) = 1`` (:data:`X0`). igbt experiments take numeric initial states,
  and without a biomass measurement the data cannot tell the dry weight: only ``X(0)/Y_XS``,
  ``Y_EX·X(0)`` (and an uptake rate times ``X(0)``) are identifiable, so any stated dry weight
  would scale ``Y_XS``, ``Y_EX`` and ``q`` and leave every prediction unchanged
  (docs/real-data.md);
* five outputs (``glucose``, ``xylose``, ``ethanol``, ``acetate``, ``furfural``), each sample
  with its σ = a·|y| + b (:data:`NOISE`, also the study's noise model);
* the model (:func:`model_json`) is the plain one-substrate Monod model: glucose consumed for
  growth, ethanol formed with growth, xylose, acetate and furfural carried along unconsumed —
  the model the diagnosis starts from (``sequential_uptake(Xyl)`` is what the data ask for).

The module reads the CSV with the standard library: ``dtuprosys`` is needed only to have the file
(``pip install igbt[realdata]``; importing it would import pandas).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from igbt_core.errors import DatasetError
from igbt_core.realdata import ExampleFiles

__all__ = [
    "COLUMNS",
    "EXPERIMENT_ID",
    "NOISE",
    "X0",
    "Samples",
    "dataset_path",
    "experiment_body",
    "load_samples",
    "measurement_rows",
    "model_json",
    "sigma",
    "study_json",
    "write_example",
]

#: the CSV's columns -> (the model's output, the state it measures)
COLUMNS: dict[str, tuple[str, str]] = {
    "glucose": ("glucose", "Glc"),
    "xylose": ("xylose", "Xyl"),
    "ethanol": ("ethanol", "EtOH"),
    "acetic_acid": ("acetate", "HAc"),
    "furfural": ("furfural", "Fur"),
}
#: σ = a·|y| + b per output (g/L): 3 % of the value (HPLC repeatability with sample dilution)
#: plus a floor near the quantification limit of each compound
NOISE: dict[str, dict[str, float]] = {
    "a": {"glucose": 0.03, "xylose": 0.03, "ethanol": 0.03, "acetate": 0.03, "furfural": 0.03},
    "b": {"glucose": 0.1, "xylose": 0.1, "ethanol": 0.1, "acetate": 0.05, "furfural": 0.01},
}
#: the initial biomass in the biomass unit: X is relative to the unmeasured initial dry weight (the
#: data cannot tell it: only X(0)/Y_XS, Y_EX·X(0), q·X(0) are identifiable)
X0 = 1.0
EXPERIMENT_ID = "hplc"


@dataclass(frozen=True)
class Samples:
    """The HPLC samples: times (h) and the concentration of each CSV column (g/L)."""

    t: tuple[float, ...]
    values: dict[str, tuple[float, ...]]


def dataset_path() -> Path:
    """The CSV inside the installed ``dtuprosys`` package (a clear error without it)."""
    try:
        root = resources.files("dtuprosys")
    except ModuleNotFoundError:
        raise DatasetError("the HPLC example needs the 'dtuprosys' package: pip install 'igbt[realdata]'",
                           field="dtuprosys") from None
    return Path(str(root / "chemometrics" / "datasets" / "data" / "fermentation_hplc.csv"))


def load_samples(path: Path | None = None) -> Samples:
    """The samples of the CSV in time order; a malformed file is a ``DatasetError`` naming the line."""
    where = path or dataset_path()
    rows: list[tuple[float, dict[str, float]]] = []
    with where.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = {"time", *COLUMNS} - set(reader.fieldnames or ())
        if missing:
            raise DatasetError(f"missing columns {sorted(missing)}", field=where.name)
        for line, row in enumerate(reader, start=2):
            try:
                t, vals = float(row["time"]), {c: float(row[c]) for c in COLUMNS}
            except (TypeError, ValueError):
                raise DatasetError("non-numeric value", field=f"{where.name} line {line}") from None
            if not all(math.isfinite(v) and v >= 0 for v in (t, *vals.values())):
                raise DatasetError("negative or non-finite value", field=f"{where.name} line {line}")
            rows.append((t, vals))
    rows.sort(key=lambda r: r[0])
    return Samples(tuple(t for t, _ in rows), {c: tuple(v[c] for _, v in rows) for c in COLUMNS})


def sigma(output: str, value: float) -> float:
    """σ of one sample (:data:`NOISE`)."""
    return NOISE["a"][output] * abs(value) + NOISE["b"][output]


def model_json() -> dict[str, Any]:
    """The plain one-substrate Monod model (concentrations, constant volume, latent biomass)."""
    return {
        "name": "hplc_monod",
        "description": "Batch ethanol fermentation of a lignocellulosic hydrolysate: Monod growth on glucose, "
        "growth-associated ethanol; xylose, acetic acid and furfural carried along unconsumed. Biomass is latent.",
        "states": [
            {"name": "X", "unit": "X(0)",
             "description": "biomass relative to its initial concentration (not measured)"},
            {"name": "Glc", "unit": "g/L", "description": "glucose"},
            {"name": "Xyl", "unit": "g/L", "description": "xylose (not consumed in this model)"},
            {"name": "EtOH", "unit": "g/L", "description": "ethanol"},
            {"name": "HAc", "unit": "g/L", "description": "acetic acid"},
            {"name": "Fur", "unit": "g/L", "description": "furfural"},
        ],
        "parameters": [
            {"name": "mu_max", "lower": 0.01, "upper": 2.0, "unit": "1/h",
             "description": "maximum specific growth rate"},
            {"name": "K_S", "lower": 0.01, "upper": 100.0, "unit": "g/L", "description": "Monod constant of glucose"},
            {"name": "Y_XS", "lower": 0.001, "upper": 1000.0, "unit": "X(0)/(g/L Glc)",
             "description": "biomass formed per glucose consumed, in units of the initial biomass"},
            {"name": "Y_EX", "lower": 0.0001, "upper": 100.0, "unit": "(g/L EtOH)/X(0)",
             "description": "ethanol formed per biomass formed (biomass in units of the initial biomass)"},
        ],
        "rates": {"mu": "mu_max*Glc/(K_S + Glc)"},
        "derivatives": {"X": "mu*X", "Glc": "-mu*X/Y_XS", "Xyl": "0", "EtOH": "Y_EX*mu*X", "HAc": "0", "Fur": "0"},
        "outputs": {out: state for out, state in COLUMNS.values()},
    }


def experiment_body(samples: Samples) -> dict[str, Any]:
    """The batch experiment: initial state from the first sample, X(0) = :data:`X0` (relative)."""
    x0 = {"X": X0, **{state: samples.values[col][0] for col, (_, state) in COLUMNS.items()}}
    return {"id": EXPERIMENT_ID, "role": "fit", "initial_state": x0, "t_end": samples.t[-1],
            "description": "dtuprosys fermentation_hplc.csv: one lignocellulosic-hydrolysate batch (constant volume)"}


def measurement_rows(samples: Samples) -> list[list[Any]]:
    """``experiment_id,time,output,value,sigma`` rows of every sample after the first (the first is
    the initial state)."""
    rows = []
    for k, t in enumerate(samples.t):
        if k == 0:
            continue
        for col, (out, _) in COLUMNS.items():
            v = samples.values[col][k]
            rows.append([EXPERIMENT_ID, repr(t), out, repr(v), repr(sigma(out, v))])
    return rows


def study_json() -> dict[str, Any]:
    """The study config (the model is ``model.json``): the noise model of the σ column, and M_id
    with the initial conditions known (the first sample, and X(0) = 1 by the choice of unit)."""
    return {"noise": NOISE, "n_sim": 300, "n_ref": 5, "seed": 0, "identifiability": {"initial_conditions": "known"}}


def write_example(out: Path) -> ExampleFiles:
    """Write experiments.json, measurements.csv (with σ), model.json and study.json into ``out``."""
    samples = load_samples()
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "experiments.json": json.dumps([experiment_body(samples)], indent=1),
        "model.json": json.dumps(model_json(), indent=1),
        "study.json": json.dumps(study_json(), indent=1),
    }
    for name, text in files.items():
        (out / name).write_text(text + "\n")
    rows = measurement_rows(samples)
    with (out / "measurements.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["experiment_id", "time", "output", "value", "sigma"])
        writer.writerows(rows)
    summary = (f"one batch fermentation of dtuprosys, {len(samples.t)} HPLC samples over {samples.t[-1]:.1f} h "
               f"({len(rows)} measurements of {', '.join(o for o, _ in COLUMNS.values())}); biomass latent and "
               f"relative (X(0) = {X0:g}); plain one-substrate Monod model (xylose not consumed)")
    paths = tuple(out / n for n in ("experiments.json", "measurements.csv", "model.json", "study.json"))
    return ExampleFiles(out=out, files=paths, summary=summary,
                        counts={"experiments": 1, "samples": len(samples.t), "measurements": len(rows)})
