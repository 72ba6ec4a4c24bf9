"""A PEtab v1 problem as an igbt symbolic system, experiments and a likelihood with its gradient.

The tables are read with the ``petab`` library, observable and noise formulas with its parser
(``petab.v1.math.sympify_petab``), the model with libsbml and sbmlmath (:mod:`.sbml`).

Mapping onto igbt's simulator (autonomous ODEs, numeric initial states, piecewise-constant
exogenous quantities):

* igbt's parameters θ are the PEtab parameters with ``estimate = 1``, on the linear scale;
* a model quantity whose value differs between conditions is a sum over the conditions of an
  indicator constant times its value there (an igbt constant set per experiment);
* a state whose initial value depends on θ is integrated as the shift ``z = x - x0(θ)`` so that
  its sensitivity starts at ∂x0/∂θ exactly;
* SBML's ``time`` is an extra state with derivative 1.

Observable and noise formulas are evaluated outside the kernels, from outputs that are the model
quantities they use, with the chain rule for the gradient.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from igbt_core.models.symbolic import SymbolicSystem
from igbt_core.petab.sbml import TIME, PetabImportError, SbmlModel, read_sbml
from igbt_core.simulate import Experiment, SimOptions, prepare, simulate
from igbt_core.simulate.codegen import CompiledModel, compile_system

__all__ = ["ImportedProblem", "Likelihood", "PetabImportError", "PetabTables", "import_problem"]

LOG2PI = math.log(2.0 * math.pi)
LN10 = math.log(10.0)


@dataclass(frozen=True)
class Likelihood:
    llh: float
    chi2: float
    n_measurements: int
    gradient: np.ndarray | None  # d llh / d θ (linear scale), one per estimated parameter
    simulation: np.ndarray  # the simulated observable, one per measurement row
    simulation_seconds: float


@dataclass
class _Group:
    """Measurement rows that share condition, observable and overrides: one vectorised evaluation."""

    experiment: int
    rows: np.ndarray  # indices into the measurement table
    time_index: np.ndarray  # into the experiment's output times
    measured: np.ndarray
    transform: str
    h: Callable[..., Any]  # (M, θ) → value
    dh: Callable[..., Any]  # (M, θ) → [∂h/∂M..., ∂h/∂θ...]
    s: Callable[..., Any]
    ds: Callable[..., Any]


class PetabTables:
    """A PEtab v1 problem read (tables by ``petab``, the model by :func:`read_sbml`), not compiled:
    θ (the estimated parameters), their nominal values, scales and bounds, the fixed parameters,
    and the values of table cells and of each condition's quantities in terms of θ."""

    def __init__(self, yaml_path: str | Path) -> None:
        import petab.v1 as petab

        self.yaml_path = Path(yaml_path)
        files = _sbml_file(self.yaml_path)  # the YAML's shape first: petab's reader raises KeyError otherwise
        try:
            problem = petab.Problem.from_yaml(str(yaml_path))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise PetabImportError(f"the petab library cannot read the problem ({type(exc).__name__}: "
                                   f"{str(exc)[:200]})", field="yaml") from None
        self.petab_problem = problem
        self.sbml: SbmlModel = read_sbml(files)
        par = problem.parameter_df
        if par is None or problem.measurement_df is None or problem.observable_df is None:
            raise PetabImportError("needs parameter, measurement and observable tables", field="yaml")
        est = par[par["estimate"] == 1]
        self.parameter_ids: tuple[str, ...] = tuple(str(i) for i in est.index)
        self.theta_symbols = tuple(sp.Symbol(i, real=True) for i in self.parameter_ids)
        self.nominal = np.array([float(v) for v in est["nominalValue"]], dtype=float)
        self.scales = tuple(str(s) for s in est["parameterScale"])
        self.lower = np.array([float(v) for v in est["lowerBound"]], dtype=float)
        self.upper = np.array([float(v) for v in est["upperBound"]], dtype=float)
        for pid, scale in zip(self.parameter_ids, self.scales, strict=True):
            if scale not in ("lin", "log", "log10"):
                raise PetabImportError(f"unknown parameterScale {scale!r}", field=f"parameter_table[{pid}]")
        self.fixed: dict[sp.Symbol, sp.Expr] = {
            sp.Symbol(str(i), real=True): sp.Float(float(v))
            for i, v in par[par["estimate"] != 1]["nominalValue"].items()
        }
        meas = problem.measurement_df
        if "preequilibrationConditionId" in meas and meas["preequilibrationConditionId"].notna().any():
            bad = meas.index[meas["preequilibrationConditionId"].notna()][0]
            raise PetabImportError(
                "uses pre-equilibration, which igbt does not import", field=f"measurement_table[{bad}]"
            )
        times = meas["time"].astype(float)
        if not np.all(np.isfinite(times)):
            raise PetabImportError(
                "steady-state measurements (time inf) are not imported", field="measurement_table.time"
            )
        self.condition_ids = tuple(dict.fromkeys(str(c) for c in meas["simulationConditionId"]))

    def value(self, raw: Any, where: str) -> sp.Expr:
        """A table cell: a number, or a PEtab parameter id (estimated: its θ symbol; fixed: its value)."""
        if isinstance(raw, (int, float, np.floating, np.integer)):
            if not math.isfinite(float(raw)):
                raise PetabImportError("is not a finite number (NaN/inf cells are not imported)", field=where)
            return sp.Float(float(raw))
        text = str(raw).strip()
        try:
            return self.value(float(text), where)
        except ValueError:
            pass
        s = sp.Symbol(text, real=True)
        if s in self.theta_symbols:
            return s
        if s in self.fixed:
            return self.fixed[s]
        raise PetabImportError(f"{text!r} is neither a number nor a parameter of the parameter table", field=where)

    def condition_values(self, problem: Any, cid: str) -> dict[sp.Symbol, sp.Expr]:
        """Entity values (and species initial values) in condition ``cid``, in terms of θ."""
        model = self.sbml
        values: dict[sp.Symbol, sp.Expr] = dict(model.entities)
        values.update({s: e for s, e in model.initial.items()})
        for s in list(model.entities):
            if s in self.fixed:
                values[s] = self.fixed[s]
            elif s in self.theta_symbols:
                values[s] = s
        cond = problem.condition_df
        if cond is not None and cid in cond.index:
            for col, raw in cond.loc[cid].items():
                if col == "conditionName":
                    continue
                s = sp.Symbol(str(col), real=True)
                if s not in values:
                    raise PetabImportError(
                        "sets something that is not a constant parameter, compartment or species of the model",
                        field=f"condition_table[{cid}].{col}",
                    )
                if _is_nan(raw):
                    continue  # PEtab v1: an empty cell keeps the model's value (no pre-equilibration here)
                values[s] = self.value(raw, f"condition_table[{cid}].{col}")
        elif cond is not None:
            raise PetabImportError("is not in the condition table", field=f"simulationConditionId {cid}")
        # resolve entities that refer to others (initial assignments); θ symbols stay
        entity_syms = set(values)
        resolved = dict(values)
        for _ in range(len(values) + 1):
            changed = False
            for s, e in resolved.items():
                if e.free_symbols & entity_syms - set(self.theta_symbols):
                    new = e.xreplace({k: v for k, v in resolved.items() if k != s})
                    if new != e:
                        resolved[s] = new
                        changed = True
            if not changed:
                break
        for s, e in resolved.items():
            left = e.free_symbols - set(self.theta_symbols) - {TIME}
            if left:
                raise PetabImportError(f"depends on {sorted(map(str, left))}, which have no value", field=str(s))
        return resolved

    def input_pieces(self, per_cond: dict[sp.Symbol, sp.Expr], cid: str) -> dict[str, list[list[float]]]:
        """The piecewise-constant inputs of condition ``cid`` as igbt pieces ``[[s, e, v], …]`` (empty
        pieces, s ≥ e, left out). Starts, ends and values must be numbers there (not θ)."""
        out: dict[str, list[list[float]]] = {}
        for u, pieces in self.sbml.inputs.items():
            rows = []
            for k, piece in enumerate(pieces):
                vals = []
                for what, e in (("start", piece.start), ("end", piece.end), ("value", piece.value)):
                    v = e.xreplace(per_cond)
                    if not v.is_Number:
                        raise PetabImportError(
                            f"piece {k + 1} of input {u}: its {what} depends on estimated parameters "
                            f"({sorted(map(str, v.free_symbols))}); igbt inputs are numbers per experiment",
                            field=f"condition_table[{cid}]",
                        )
                    vals.append(float(v))
                if vals[0] < vals[1]:
                    rows.append(vals)
            out[str(u)] = rows
        return out


class ImportedProblem(PetabTables):
    """A PEtab problem ready for :meth:`likelihood`. Build it with :func:`import_problem`."""

    def __init__(self, yaml_path: str | Path) -> None:
        t0 = time.perf_counter()
        super().__init__(yaml_path)
        self._build(self.petab_problem)
        self.compile_seconds = time.perf_counter() - t0

    def _build(self, problem: Any) -> None:  # noqa: C901 - the mapping in one place
        meas = problem.measurement_df
        per_cond = {c: self.condition_values(problem, c) for c in self.condition_ids}
        model = self.sbml
        nc = len(self.condition_ids)
        indicators = [sp.Symbol(f"cond{i}", real=True) for i in range(nc)]
        constants: list[sp.Symbol] = []
        const_values: list[list[float]] = []  # per constant, per condition

        def combined(s: sp.Symbol) -> sp.Expr:
            vals = [per_cond[c][s] for c in self.condition_ids]
            if all(v == vals[0] for v in vals):
                return vals[0]
            if all(v.is_Number for v in vals):
                k = sp.Symbol(f"w{len(constants)}", real=True)
                constants.append(k)
                const_values.append([float(v) for v in vals])
                return k
            return sp.Add(*[d * v for d, v in zip(indicators, vals, strict=True)])

        entity_map = {s: combined(s) for s in model.entities if s not in _input_only(model)}
        # states: numeric per-condition initial value, or a shift by x0(θ)
        state_syms = list(model.states)
        uses_time = any(TIME in e.free_symbols for e in model.rhs.values())
        x_of: dict[sp.Symbol, sp.Expr] = {}
        x0_numeric: list[list[float]] = []
        for s in state_syms:
            vals = [per_cond[c][s] for c in self.condition_ids]
            if all(v.is_Number for v in vals):
                x_of[s] = s
                x0_numeric.append([float(v) for v in vals])
            else:
                x_of[s] = s + combined(s)  # z = x - x0: integrate z from 0
                x0_numeric.append([0.0] * nc)
        full = {**entity_map, **x_of}
        rhs = [model.rhs[s].xreplace(full) for s in state_syms]
        self._observables(problem, full)
        uses_time = uses_time or any(TIME in e.free_symbols for e in self._output_exprs)
        if uses_time:
            state_syms.append(TIME)
            rhs.append(sp.Integer(1))
            x0_numeric.append([0.0] * nc)
        # rename every symbol to a plain identifier for the kernels
        ren: dict[sp.Symbol, sp.Symbol] = {}
        ren.update({s: sp.Symbol(f"x{i}", real=True) for i, s in enumerate(state_syms)})
        ren.update({s: sp.Symbol(f"p{i}", real=True) for i, s in enumerate(self.theta_symbols)})
        exo = indicators + constants
        ren.update({s: sp.Symbol(f"c{i}", real=True) for i, s in enumerate(exo)})
        input_syms = list(model.inputs)
        ren.update({s: sp.Symbol(f"u{i}", real=True) for i, s in enumerate(input_syms)})
        outputs = [e.xreplace(ren) for e in self._output_exprs] or [sp.Integer(0)]
        for i, e in enumerate(rhs + outputs):
            left = e.xreplace(ren).free_symbols - set(ren.values())
            if left:
                where = f"state {state_syms[i]}" if i < len(rhs) else "observable_table"
                raise PetabImportError(f"uses {sorted(map(str, left))}, which have no value", field=where)
        system = SymbolicSystem(
            name=self.yaml_path.stem,
            states=tuple(ren[s] for s in state_syms),
            parameters=tuple(ren[s] for s in self.theta_symbols),
            inputs=tuple(ren[s] for s in input_syms),
            constants=tuple(ren[s] for s in exo),
            rhs=tuple(e.xreplace(ren) for e in rhs),
            output_names=tuple(f"m{i}" for i in range(len(outputs))),
            outputs=tuple(outputs),
            nonnegative=tuple(False for _ in state_syms),
        )
        self.system = system
        self.compiled: CompiledModel = compile_system(system)
        x0 = np.array(x0_numeric, dtype=float).reshape(len(state_syms), nc)
        exps = []
        for i, cid in enumerate(self.condition_ids):
            rows = meas[meas["simulationConditionId"] == cid]
            t_out = tuple(sorted(set(float(t) for t in rows["time"])))
            t_end = max(t_out[-1], 1e-6) if t_out else 1.0
            consts = {f"c{j}": (1.0 if j == i else 0.0) for j in range(nc)}
            consts.update({f"c{nc + k}": const_values[k][i] for k in range(len(constants))})
            pieces = self.input_pieces(per_cond[cid], cid)
            inputs = {str(ren[u]): pieces[str(u)] for u in input_syms}
            exps.append(
                Experiment(
                    id=cid,
                    initial_state={f"x{j}": float(x0[j, i]) for j in range(len(state_syms))},
                    t_end=t_end,
                    t_out=t_out,
                    constants=consts,
                    inputs=inputs,
                )
            )
        self.experiments = tuple(exps)
        self.prepared = prepare(self.compiled, exps)
        self._groups = self._measurement_groups(problem)

    def _observables(self, problem: Any, full: dict[sp.Symbol, sp.Expr]) -> None:
        from petab.v1.math import sympify_petab

        obs = problem.observable_df
        model = self.sbml
        known = set(model.entities) | set(model.states) | set(model.assignments) | set(model.inputs) | {TIME}
        self._output_index: dict[sp.Symbol, int] = {}
        self._output_exprs: list[sp.Expr] = []
        self._obs_formula: dict[str, sp.Expr] = {}
        self._noise_formula: dict[str, sp.Expr] = {}
        self._transform: dict[str, str] = {}
        for oid, row in obs.iterrows():
            where = f"observable_table[{oid}]"
            dist = str(row.get("noiseDistribution", "normal") or "normal")
            if dist in ("nan", ""):
                dist = "normal"
            if dist != "normal":
                raise PetabImportError(f"noiseDistribution {dist!r} is not imported (only normal)", field=where)
            tr = str(row.get("observableTransformation", "lin") or "lin")
            tr = "lin" if tr in ("nan", "") else tr
            if tr not in ("lin", "log", "log10"):
                raise PetabImportError(f"observableTransformation {tr!r} is not imported", field=where)
            self._transform[str(oid)] = tr
            # PEtab's own grammar (ANTLR) parses the formulas into sympy: no eval of the text
            h = _petab_expr(sympify_petab(row["observableFormula"]), f"{where}.observableFormula")
            noise = _petab_expr(sympify_petab(row["noiseFormula"]), f"{where}.noiseFormula")
            noise = noise.xreplace({sp.Symbol(str(oid), real=True): h})
            for formula in (h, noise):
                for s in formula.free_symbols:
                    if s in known and s not in self._output_index:
                        expr = model.assignments.get(s, s)
                        self._output_index[s] = len(self._output_exprs)
                        self._output_exprs.append(expr.xreplace(model.assignments).xreplace(full))
            self._obs_formula[str(oid)] = h
            self._noise_formula[str(oid)] = noise

    def _measurement_groups(self, problem: Any) -> list[_Group]:
        from petab.v1 import split_parameter_replacement_list

        meas = problem.measurement_df.reset_index(drop=True)
        m_syms = sorted(self._output_index, key=self._output_index.get)  # type: ignore[arg-type]
        M = [sp.Symbol(f"M{i}", real=True) for i in range(len(m_syms))]
        to_m = dict(zip(m_syms, M, strict=True))
        args = M + list(self.theta_symbols)
        cols = [c for c in ("observableParameters", "noiseParameters") if c in meas]
        keys: dict[tuple[Any, ...], list[int]] = {}
        for r, row in meas.iterrows():
            key = (str(row["simulationConditionId"]), str(row["observableId"])) + tuple(str(row[c]) for c in cols)
            keys.setdefault(key, []).append(int(r))  # type: ignore[arg-type]
        groups: list[_Group] = []
        for key, rows in keys.items():
            cid, oid = key[0], key[1]
            where = f"measurement_table[{rows[0]}]"
            if oid not in self._obs_formula:
                raise PetabImportError(f"names observable {oid!r}, which is not in the observable table", field=where)
            subs: dict[sp.Symbol, sp.Expr] = {}
            for col, prefix in (("observableParameters", "observableParameter"), ("noiseParameters", "noiseParameter")):
                raw = meas.at[rows[0], col] if col in meas else np.nan
                values = split_parameter_replacement_list(raw)
                for i, v in enumerate(values):
                    subs[sp.Symbol(f"{prefix}{i + 1}_{oid}", real=True)] = self.value(v, f"{where}.{col}")
            exprs = []
            for formula in (self._obs_formula[oid], self._noise_formula[oid]):
                e = formula.xreplace(subs).xreplace(to_m).xreplace(self.fixed)
                left = e.free_symbols - set(args)
                if left:
                    raise PetabImportError(f"leaves {sorted(map(str, left))} without a value", field=where)
                exprs.append(e)
            h, s = exprs
            ti = np.array(
                [self.experiments[self.condition_ids.index(cid)].t_out.index(float(meas.at[r, "time"])) for r in rows]
            )
            groups.append(
                _Group(
                    experiment=self.condition_ids.index(cid),
                    rows=np.array(rows),
                    time_index=ti,
                    measured=meas.loc[rows, "measurement"].to_numpy(dtype=float),
                    transform=self._transform[oid],
                    h=sp.lambdify(args, h, "numpy"),
                    dh=sp.lambdify(args, [sp.diff(h, a) for a in args], "numpy"),
                    s=sp.lambdify(args, s, "numpy"),
                    ds=sp.lambdify(args, [sp.diff(s, a) for a in args], "numpy"),
                )
            )
        self.n_measurements = len(meas)
        return groups

    # ------------------------------------------------------------------ likelihood
    def likelihood(
        self, theta: np.ndarray | None = None, *, gradient: bool = False, options: SimOptions | None = None
    ) -> Likelihood:
        """PEtab's log-likelihood at ``theta`` (linear scale; default: the nominal values)."""
        th = self.nominal if theta is None else np.asarray(theta, dtype=float)
        opts = options or SimOptions(rtol=1e-8, atol=1e-10, max_steps=200_000)
        t0 = time.perf_counter()
        sim = simulate(self.compiled, th, self.prepared, sensitivities=gradient, options=opts)
        seconds = time.perf_counter() - t0
        n_theta = len(th)
        llh, chi2 = 0.0, 0.0
        grad = np.zeros(n_theta)
        values = np.full(self.n_measurements, np.nan)
        if not np.all(sim.ok):
            return Likelihood(-math.inf, math.inf, self.n_measurements, None, values, seconds)
        for g in self._groups:
            nm = len(self._output_index)
            Mv = sim.y[0, g.experiment, g.time_index, :nm]  # (k, nm)
            cols = [Mv[:, i] for i in range(nm)] + [np.full(len(g.rows), v) for v in th]
            h = np.broadcast_to(np.asarray(g.h(*cols), dtype=float), g.measured.shape)
            sig = np.broadcast_to(np.asarray(g.s(*cols), dtype=float), g.measured.shape)
            values[g.rows] = h
            y = g.measured
            if g.transform == "lin":
                r = (y - h) / sig
                term = -0.5 * (LOG2PI + 2 * np.log(sig)) - 0.5 * r**2
            elif g.transform == "log":
                r = (np.log(y) - np.log(h)) / sig
                term = -0.5 * (LOG2PI + 2 * np.log(sig * y)) - 0.5 * r**2
            else:
                r = (np.log10(y) - np.log10(h)) / sig
                term = -0.5 * (LOG2PI + 2 * np.log(sig * y * LN10)) - 0.5 * r**2
            llh += float(np.sum(term))
            chi2 += float(np.sum(r**2))
            if gradient:
                assert sim.dy is not None
                dM = sim.dy[0, g.experiment, g.time_index, :nm, :]  # (k, nm, nθ)
                dh = _chain(g.dh(*cols), dM, y.shape)
                ds = _chain(g.ds(*cols), dM, y.shape)
                if g.transform == "log":
                    dh = dh / h[:, None]
                elif g.transform == "log10":
                    dh = dh / (h[:, None] * LN10)
                dr = -dh / sig[:, None] - r[:, None] * ds / sig[:, None]
                grad += np.sum(-ds / sig[:, None] - r[:, None] * dr, axis=0)
        return Likelihood(llh, chi2, self.n_measurements, grad if gradient else None, values, seconds)


def _chain(parts: list[Any], dM: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """d f/d θ (k, nθ) from [∂f/∂M_1.., ∂f/∂θ_1..] and dM/dθ (k, nM, nθ)."""
    nm = dM.shape[1]
    cols = np.stack([np.broadcast_to(np.asarray(v, dtype=float), shape) for v in parts], axis=1)
    return cols[:, nm:] + np.einsum("km,kmp->kp", cols[:, :nm], dM)


def _input_only(model: SbmlModel) -> set[sp.Symbol]:
    """The entities that only the input pieces use (their starts, ends and values)."""
    pieces = {e for ps in model.inputs.values() for p in ps for e in (p.start, p.end, p.value) if e.is_Symbol}
    used: set[sp.Basic] = set()
    for group in (model.rhs, model.initial, model.assignments, model.entities):
        for e in group.values():
            used |= e.free_symbols
    return {s for s in pieces if s not in used}  # type: ignore[misc]


def _is_nan(raw: Any) -> bool:
    try:
        return math.isnan(float(raw))
    except (TypeError, ValueError):
        return False


def _sbml_file(yaml_path: Path) -> Path:
    import yaml

    try:
        data = yaml.safe_load(yaml_path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise PetabImportError(f"cannot read the problem's YAML ({type(exc).__name__})", field="yaml") from None
    if not isinstance(data, dict):
        raise PetabImportError("is not a PEtab problem (a YAML mapping)", field="yaml")
    if str(data.get("format_version")) != "1":
        raise PetabImportError("only PEtab format version 1 is imported", field="format_version")
    problems = data.get("problems") or []
    if not isinstance(problems, list) or len(problems) != 1 or not isinstance(problems[0], dict) \
            or len(problems[0].get("sbml_files") or []) != 1:
        raise PetabImportError("exactly one problem with one SBML file is imported", field="problems")
    return yaml_path.parent / str(problems[0]["sbml_files"][0])


def import_problem(yaml_path: str | Path) -> ImportedProblem:
    """Read and compile a PEtab v1 problem, or raise :class:`PetabImportError` naming the element."""
    return ImportedProblem(yaml_path)


def _petab_expr(value: object, where: str) -> sp.Expr:
    """The sympy expression PEtab's parser returned (a boolean or other object is refused)."""
    if not isinstance(value, sp.Expr):
        raise PetabImportError(f"is not a numeric expression ({type(value).__name__})", field=where)
    return value
