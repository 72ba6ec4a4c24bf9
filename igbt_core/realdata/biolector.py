"""The BioLector worked example (issue 17): 32 yeast fed-batch wells of ``pseudobatch``.

``pseudobatch`` (MIT, DTU Biosustain) ships ``datasets/data/biolector_yeast_fedbatch.csv``: four
*S. cerevisiae* strains × eight replicate wells of a RoboLector, an exponential glucose feed from
the end of the batch phase for about 36 h and a reading every 6 min: the volume (µL), the
accumulated feed (µL), biomass as light scatter (a.u.), DO % and the sample volume withdrawn
(rows C and D of the plate: 2 × 300 µL, row E: 100, 100 and 300 µL, row F: 300 µL).
:func:`write_example` turns it into an igbt dataset:

* each well is an experiment on its own feeding-time axis (h, ``t = 0`` at the feed start), its
  group is the strain (``s1`` … ``s4``), the feed ``F`` (mL/h) is the accumulated-feed series and
  the samples are withdrawals (mL) at the times the sample-volume column names;
* the one output is the light scatter (``scatter``); DO % is kept out of the model (it has no
  oxygen balance) and written only when asked;
* the model (:func:`model_json`) is a plain Monod fed-batch model in mass form whose biomass unit
  is the biomass concentration at the feed start (``c_X(0) = 1``) with the calibration
  ``scatter = offset + gain·X/V`` shared by all wells: the light scatter has no dry-weight
  calibration, so only relative biomass is observable;
* the noise model is fitted to the scatter between replicate wells (:func:`replicate_noise`).

The module reads the CSV with the standard library: ``pseudobatch`` is needed only to have the
file (``pip install igbt[realdata]``).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.errors import DatasetError
from igbt_core.realdata import ExampleFiles

__all__ = [
    "STRAINS",
    "Well",
    "dataset_path",
    "experiment_body",
    "load_wells",
    "model_json",
    "replicate_noise",
    "study_json",
    "write_example",
]

#: the dataset's strain names -> the experiments' group labels
STRAINS: dict[str, str] = {f"Yeast_strain_{i}": f"s{i}" for i in range(1, 5)}
#: the light-scatter output and the DO % output (written only with ``with_do=True``)
SCATTER, DO = "scatter", "DO"
#: every ``FEED_EVERY``-th reading of the accumulated feed becomes a point of the feed series
#: (30 min: the feed pump's 0.16 µL pulses make the 6-min rates jump by a factor two; the series
#: reproduces the accumulated volume exactly at every kept point and at every withdrawal)
FEED_EVERY = 5
_UL_PER_ML = 1000.0


@dataclass(frozen=True)
class Well:
    """One well: its readings on the feeding-time axis (h) and what was withdrawn.

    ``volume_ml`` is the broth volume at each reading before that reading's withdrawal,
    ``accumulated_ml`` the feed added since the feed start, ``withdrawals`` ``(t, mL)`` pairs."""

    id: str
    strain: str
    group: str
    t: np.ndarray
    scatter: np.ndarray
    do: np.ndarray
    volume_ml: np.ndarray
    accumulated_ml: np.ndarray
    withdrawals: tuple[tuple[float, float], ...]

    @property
    def initial_volume_ml(self) -> float:
        """The volume at the feed start, ``V(t_i) − A(t_i)`` at the first reading."""
        return float(self.volume_ml[0] - self.accumulated_ml[0])


def dataset_path() -> Path:
    """The CSV inside the installed ``pseudobatch`` package (a clear error without it)."""
    try:
        root = resources.files("pseudobatch")
    except ModuleNotFoundError:
        raise DatasetError("the BioLector example needs the 'pseudobatch' package: "
                           "pip install 'igbt[realdata]'", field="pseudobatch") from None
    return Path(str(root / "datasets" / "data" / "biolector_yeast_fedbatch.csv"))


def load_wells(path: Path | None = None) -> tuple[Well, ...]:
    """The 32 wells of the CSV, sorted by strain then well name."""
    rows: dict[str, list[dict[str, str]]] = defaultdict(list)
    with (path or dataset_path()).open(newline="") as fh:
        for row in csv.DictReader(fh):
            rows[row["Biolector well"]].append(row)
    wells = [_well(name, sorted(r, key=lambda x: float(x["Feeding time"]))) for name, r in rows.items()]
    return tuple(sorted(wells, key=lambda w: (w.group, w.id)))


def _well(name: str, rows: list[dict[str, str]]) -> Well:
    def col(key: str) -> np.ndarray:
        return np.array([float(r[key]) for r in rows])

    t, sample = col("Feeding time"), col("Sample volume")
    strain = rows[0]["Strain"]
    return Well(
        id=name,
        strain=strain,
        group=STRAINS[strain],
        t=t,
        scatter=col("Biomass concentration [light scatter]"),
        do=col("DO%"),
        volume_ml=col("Volume") / _UL_PER_ML,
        accumulated_ml=col("Accum. feed [uL]") / _UL_PER_ML,
        withdrawals=tuple((float(ti), float(v) / _UL_PER_ML) for ti, v in zip(t, sample, strict=True) if v > 0),
    )


def _feed_series(well: Well, every: int) -> list[list[float]]:
    """``[[t, A], …]`` from the feed start (0, 0): every ``every``-th reading, each withdrawal's
    reading and the last one."""
    keep = set(range(0, well.t.size, every)) | {well.t.size - 1}
    keep |= {int(np.searchsorted(well.t, t)) for t, _ in well.withdrawals}
    points = [[0.0, 0.0]] + [[float(well.t[i]), float(well.accumulated_ml[i])] for i in sorted(keep)]
    return [p for k, p in enumerate(points) if k == 0 or p[0] > points[k - 1][0]]


def experiment_body(well: Well, *, role: str = "fit", feed_every: int = FEED_EVERY,
                    substrate0: float = 1e-3) -> dict[str, Any]:
    """The ``POST /experiments`` body of one well: initial state at the feed start (glucose at
    ``substrate0`` g/L: depleted by the batch phase, an assumption; biomass 1 in units of its
    concentration there), the accumulated-feed series, the withdrawals and the strain as group."""
    v0 = well.initial_volume_ml
    return {
        "id": well.id,
        "role": role,
        "group": well.group,
        "description": f"{well.strain}, BioLector well {well.id} (pseudobatch)",
        "initial_state": {"S": substrate0 * v0, "X": v0, "V": v0},
        "inputs": {"F": {"accumulated": _feed_series(well, feed_every)}},
        "withdrawals": [[t, v] for t, v in well.withdrawals],
        "t_end": float(well.t[-1]),
    }


def model_json(offset_upper: float = 2.5) -> dict[str, Any]:
    """The plain candidate: Monod growth on the fed glucose in mass form, scatter calibrated.

    Biomass ``X`` is in units of the biomass concentration at the feed start times mL, so
    ``c_X(0) = 1`` and ``gain`` is the scatter of that biomass; ``offset`` is the scatter of the
    medium without cells, positive and below the first reading (≥ 2.76 in every well), so the
    positive log10 scale fits it without a shift. ``S_in`` fixes the unit of ``Y_XS`` and
    ``K_S``: without a substrate measurement only ``Y_XS·S_in`` and ``K_S/S_in`` are determined."""
    return {
        "name": "biolector_monod",
        "description": "S. cerevisiae fed-batch on an exponential glucose feed, Monod growth (mass form); "
        "light scatter = offset + gain·c_X with the calibration shared by all wells.",
        "volume": "V",
        "states": [
            {"name": "S", "unit": "mg", "description": "glucose mass (not measured)"},
            {"name": "X", "unit": "rel·mL", "description": "biomass, in units of its concentration at the feed start"},
            {"name": "V", "unit": "mL", "description": "broth volume"},
        ],
        "inputs": ["F"],
        "constants": {"S_in": 100.0},
        "parameters": [
            {"name": "mu_max", "lower": 0.02, "upper": 1.0, "unit": "1/h",
             "description": "maximum specific growth rate"},
            {"name": "K_S", "lower": 0.001, "upper": 10.0, "unit": "g/L", "description": "Monod constant of glucose"},
            {"name": "Y_XS", "lower": 0.005, "upper": 5.0, "unit": "rel·mL/mg",
             "description": "biomass formed per glucose consumed (relative biomass units)"},
            {"name": "gain", "lower": 0.1, "upper": 30.0, "unit": "a.u./rel",
             "description": "light scatter of the feed-start biomass concentration"},
            {"name": "offset", "lower": 0.01, "upper": offset_upper, "unit": "a.u.",
             "description": "light scatter of the cell-free medium"},
        ],
        "rates": {"c_S": "S/V", "mu": "mu_max*c_S/(K_S + c_S)"},
        "derivatives": {"S": "-mu*X/Y_XS + F*S_in", "X": "mu*X", "V": "F"},
        "outputs": {SCATTER: "offset + gain*X/V"},
    }


@dataclass(frozen=True)
class ReplicateNoise:
    """``σ = a·|y| + b`` fitted to the standard deviation between the replicate wells of each
    strain at each reading (least squares of the SD on the mean), with the median within-well
    noise from second differences for comparison."""

    a: float
    b: float
    n_points: int
    within_well_sd: float

    def noise(self) -> dict[str, dict[str, float]]:
        return {"a": {SCATTER: self.a}, "b": {SCATTER: self.b}}


def replicate_noise(wells: Sequence[Well]) -> ReplicateNoise:
    by_group: dict[str, list[Well]] = defaultdict(list)
    for w in wells:
        by_group[w.group].append(w)
    means, sds = [], []
    for group in by_group.values():
        n = min(w.scatter.size for w in group)
        y = np.stack([w.scatter[:n] for w in group])
        means.append(y.mean(axis=0))
        sds.append(y.std(axis=0, ddof=1))
    m, s = np.concatenate(means), np.concatenate(sds)
    (a, b), *_ = np.linalg.lstsq(np.c_[m, np.ones_like(m)], s, rcond=None)
    a, b = max(float(a), 0.0), max(float(b), 1e-3)
    second = [np.diff(w.scatter, 2) / math.sqrt(6.0) for w in wells]
    within = float(np.median([np.median(np.abs(d)) * 1.4826 for d in second]))
    return ReplicateNoise(a=round(a, 4), b=round(b, 4), n_points=int(m.size), within_well_sd=within)


def study_json(noise: ReplicateNoise, groups: Sequence[str]) -> dict[str, Any]:
    """The study config (the model is ``model.json``): the replicate noise model and μ_max per
    strain."""
    return {
        "noise": noise.noise(),
        "per_group": {"mu_max": list(groups)},
        # X(0) and V(0) are known by construction (the biomass unit, the measured volume); S(0) is
        # assumed, not measured: with it unknown every parameter stays structurally identifiable
        "identifiability": {"initial_conditions": ["X", "V"]},
        "n_sim": 200,
        "n_ref": 3,
        "seed": 0,
    }


def measurement_rows(well: Well, noise: ReplicateNoise, *, with_do: bool = False) -> list[list[Any]]:
    """``experiment_id,time,output,value,sigma`` rows; σ is the noise model's at the reading (so
    tools that take no study config, such as ``igbt diagnose``, weight as the study does). DO % has
    no noise model of its own: σ = 2 % + 1 (a stated guess), and it is not a model output."""
    rows = [[well.id, repr(float(t)), SCATTER, repr(float(y)), repr(round(float(noise.a * abs(y) + noise.b), 6))]
            for t, y in zip(well.t, well.scatter, strict=True)]
    if with_do:
        rows += [[well.id, repr(float(t)), DO, repr(float(y)), repr(round(float(0.02 * abs(y) + 1.0), 6))]
                 for t, y in zip(well.t, well.do, strict=True)]
    return rows


def write_example(out: Path, *, wells: Sequence[str] | None = None, with_do: bool = False,
                  feed_every: int = FEED_EVERY) -> ExampleFiles:
    """Write experiments.json, measurements.csv, model.json, study.json and noise.json (the study's
    noise model alone, for ``--noise``) into ``out``;
    ``wells`` keeps only those well ids (a smaller example, e.g. for tests)."""
    everything = load_wells()
    chosen = [w for w in everything if wells is None or w.id in set(wells)]
    if not chosen:
        raise DatasetError("no such wells in the dataset", field="wells")
    out.mkdir(parents=True, exist_ok=True)
    noise = replicate_noise(everything)
    groups = sorted({w.group for w in chosen})
    files = {
        "experiments.json": json.dumps([experiment_body(w, feed_every=feed_every) for w in chosen], indent=1),
        "model.json": json.dumps(model_json(), indent=1),
        "study.json": json.dumps(study_json(noise, groups), indent=1),
        # the same noise model alone, for the commands that take ``--noise`` (igbt design)
        "noise.json": json.dumps(noise.noise(), indent=1),
    }
    for name, text in files.items():
        (out / name).write_text(text + "\n")
    with (out / "measurements.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["experiment_id", "time", "output", "value", "sigma"])
        for w in chosen:
            writer.writerows(measurement_rows(w, noise, with_do=with_do))
    n_meas = sum(w.t.size * (2 if with_do else 1) for w in chosen)
    summary = (f"{len(chosen)} BioLector wells of pseudobatch ({len(groups)} strains as groups), {n_meas} "
               f"light-scatter readings, {sum(len(w.withdrawals) for w in chosen)} withdrawals; noise "
               f"σ = {noise.a:g}·|y| + {noise.b:g} from the replicate scatter; μ_max per strain")
    paths = tuple(out / n for n in ("experiments.json", "measurements.csv", "model.json", "study.json", "noise.json"))
    return ExampleFiles(out=out, files=paths, summary=summary,
                        counts={"experiments": len(chosen), "measurements": n_meas, "groups": len(groups)})
