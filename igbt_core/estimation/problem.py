"""``Problem``: model + experiments + measurements + noise model → residuals and objectives.

Residuals are ``r = (y^M − y(θ)) / σ`` with σ from the noise model (σ = a·|y^M| + b, Table II)
evaluated once at the measured values and held fixed, unless a measurement carries its own σ.
Φ_PI (eq 3) is ``Σ r²``; the single-output Φ_PI,ℓ (eq 5) sums one output's terms. All
optimisation variables are ``log10 θ``. Missing and multi-rate measurements are normal: each
experiment is simulated at the union of its measurement times.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from igbt_core.estimation.noise import NoiseModel
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import PreparedExperiments, SimOptions, SimulationResult, compile_model, prepare, simulate
from igbt_core.simulate.experiment import Experiment

__all__ = ["Measurement", "Problem", "EvaluationCounter", "measurements_from_tables"]


@dataclass(frozen=True)
class Measurement:
    """One measured value of one output of one experiment (σ optional: else the noise model)."""

    experiment_id: str
    t: float
    output: str
    value: float
    sigma: float | None = None


def measurements_from_tables(data: Mapping[str, Mapping[str, np.ndarray]]) -> list[Measurement]:
    """``{exp: {"t": …, output: …}}`` (NaN = missing) → a list of measurements."""
    out: list[Measurement] = []
    for exp_id, table in data.items():
        t = np.asarray(table["t"], dtype=float)
        for name, values in table.items():
            if name == "t":
                continue
            for ti, v in zip(t, np.asarray(values, dtype=float), strict=True):
                if np.isfinite(v):
                    out.append(Measurement(exp_id, float(ti), name, float(v)))
    return out


@dataclass
class EvaluationCounter:
    """Simulation counts: state-only and sensitivity simulations, each of all fit experiments."""

    state_sims: int = 0
    sensitivity_sims: int = 0

    def copy(self) -> EvaluationCounter:
        return EvaluationCounter(self.state_sims, self.sensitivity_sims)


@dataclass
class Problem:
    """Parameter identification problem (eqs 2–5) over the ``fit`` experiments.

    ``measurements`` of experiments not in ``experiments`` or of unknown outputs raise
    ``ValueError`` naming the measurement. Validation experiments (role ``validate``) may be
    passed; they are simulated for prediction metrics but do not enter Φ.
    """

    model: ModelSpec
    experiments: Sequence[Experiment]
    measurements: Sequence[Measurement]
    noise: NoiseModel
    options: SimOptions = field(default_factory=SimOptions)
    counter: EvaluationCounter = field(default_factory=EvaluationCounter)

    def __post_init__(self) -> None:
        self.compiled = compile_model(self.model)
        self.parameter_names = self.model.parameter_names
        self.output_names = self.model.output_names
        self.prior_lower = np.array(self.model.lower_bounds)
        self.prior_upper = np.array(self.model.upper_bounds)
        ids = [e.id for e in self.experiments]
        if len(set(ids)) != len(ids):
            raise ValueError("experiment ids must be unique")
        fit_ids = [e.id for e in self.experiments if e.role == "fit"]
        by_exp: dict[str, list[Measurement]] = {i: [] for i in ids}
        for k, m in enumerate(self.measurements):
            if m.experiment_id not in by_exp:
                raise ValueError(f"measurements[{k}].experiment_id: unknown experiment {m.experiment_id!r}")
            if m.output not in self.output_names:
                raise ValueError(f"measurements[{k}].output: unknown output {m.output!r}")
            if not (math.isfinite(m.t) and math.isfinite(m.value)):
                raise ValueError(f"measurements[{k}]: t and value must be finite")
            if m.sigma is not None and not (math.isfinite(m.sigma) and m.sigma > 0):
                raise ValueError(f"measurements[{k}].sigma: must be a positive finite number")
            by_exp[m.experiment_id].append(m)
        self.by_experiment = by_exp
        fit = [e for e in self.experiments if e.id in fit_ids and by_exp[e.id]]
        self.fit_experiments = tuple(e.with_t_out(sorted({m.t for m in by_exp[e.id]})) for e in fit)
        self._build_index()

    # ------------------------------------------------------------------ indexing
    def _build_index(self) -> None:
        """Flat measurement vector with (experiment, time index, output index) per entry."""
        e_idx, t_idx, o_idx, values, sigmas = [], [], [], [], []
        for e, exp in enumerate(self.fit_experiments):
            times = list(exp.t_out)
            pos = {t: i for i, t in enumerate(times)}
            for m in sorted(self.by_experiment[exp.id], key=lambda m: (m.t, m.output)):
                j = self.output_names.index(m.output)
                e_idx.append(e)
                t_idx.append(pos[m.t])
                o_idx.append(j)
                values.append(m.value)
                sigmas.append(
                    m.sigma if m.sigma is not None else float(self.noise.sigma(m.output, np.array([m.value]))[0])
                )
        self.e_idx = np.array(e_idx, dtype=np.int64)
        self.t_idx = np.array(t_idx, dtype=np.int64)
        self.o_idx = np.array(o_idx, dtype=np.int64)
        self.y_meas = np.array(values, dtype=float)
        self.sigma = np.array(sigmas, dtype=float)
        if np.any(~np.isfinite(self.sigma)) or np.any(self.sigma <= 0):
            raise ValueError("every measurement needs a positive σ (check the noise model)")
        self._prepared: PreparedExperiments | None = (
            prepare(self.compiled, self.fit_experiments, self.model.constants) if self.fit_experiments else None
        )

    @property
    def n_measurements(self) -> int:
        return int(self.y_meas.size)

    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    @property
    def prepared(self) -> PreparedExperiments:
        if self._prepared is None:
            raise ValueError("the problem has no measurements on any fit experiment")
        return self._prepared

    # ------------------------------------------------------------------ simulation
    def simulate(self, theta: np.ndarray, sensitivities: bool = False) -> SimulationResult:
        """Simulate θ (n, np) linear units on the fit experiments at the measurement times."""
        theta = np.atleast_2d(theta)
        if sensitivities:
            self.counter.sensitivity_sims += theta.shape[0]
        else:
            self.counter.state_sims += theta.shape[0]
        return simulate(self.compiled, theta, self.prepared, sensitivities=sensitivities, options=self.options)

    def residuals_from(self, y: np.ndarray) -> np.ndarray:
        """r = (y^M − y)/σ, shape (n, m), from simulated outputs y (n, ne, maxout, ny)."""
        pred = y[:, self.e_idx, self.t_idx, self.o_idx]
        return (self.y_meas - pred) / self.sigma

    def objectives_from(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Φ_PI (n,) (eq 3) and Φ_PI,ℓ (n, ny) (eq 5); NaN where a simulation failed."""
        r2 = self.residuals_from(y) ** 2
        phi_out = np.zeros((y.shape[0], len(self.output_names)))
        for j in range(len(self.output_names)):
            mask = self.o_idx == j
            phi_out[:, j] = r2[:, mask].sum(axis=1)
        return r2.sum(axis=1), phi_out

    def objectives_by_experiment(self, y: np.ndarray) -> np.ndarray:
        """Φ_PI,ℓ of each fit experiment (n, n_experiments, ny): the terms of eq 5 summed per
        experiment (their sum over experiments is :meth:`objectives_from`'s ``phi_out``); NaN
        where a simulation failed, 0 where an experiment has no data of that output."""
        r2 = self.residuals_from(y) ** 2
        ny = len(self.output_names)
        key = self.e_idx * ny + self.o_idx
        out = np.zeros((y.shape[0], len(self.fit_experiments) * ny))
        for k in np.unique(key):
            out[:, k] = r2[:, key == k].sum(axis=1)
        return out.reshape(y.shape[0], len(self.fit_experiments), ny)

    def objective(self, log10_theta: np.ndarray) -> float:
        """Φ_PI at one point (inf if the simulation fails)."""
        res = self.simulate(10.0 ** np.asarray(log10_theta, dtype=float))
        if not res.feasible[0]:
            return math.inf
        return float(self.objectives_from(res.y)[0][0])

    def residuals_and_jacobian(self, log10_theta: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """r (m,) and ∂r/∂log10θ (m, np) = −(∂y/∂log10θ)/σ from forward sensitivities."""
        res = self.simulate(10.0 ** np.asarray(log10_theta, dtype=float), sensitivities=True)
        if not res.feasible[0]:
            return None
        r = self.residuals_from(res.y)[0]
        dy = res.dy_log10()[0][self.e_idx, self.t_idx, self.o_idx, :]
        return r, -dy / self.sigma[:, None]

    def gradient(self, log10_theta: np.ndarray) -> tuple[float, np.ndarray] | None:
        """Φ and ∇Φ w.r.t. log10θ: ∇Φ = −2 Σ (y^M − y)ᵀ C⁻¹ ∂y/∂θ (eq 6, sign corrected)."""
        out = self.residuals_and_jacobian(log10_theta)
        if out is None:
            return None
        r, J = out
        return float(r @ r), 2.0 * (J.T @ r)

    # ------------------------------------------------------------------ bounds
    def log10_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.log10(self.prior_lower), np.log10(self.prior_upper)
