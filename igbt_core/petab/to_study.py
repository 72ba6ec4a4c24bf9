"""A PEtab v1 problem as an igbt study: a :class:`~igbt_core.models.spec.ModelSpec`, experiments,
measurements and a :class:`~igbt_core.estimation.config.StudyConfig` (docs/petab.md, "Import into
a study").

Unlike :class:`~igbt_core.petab.problem.ImportedProblem` (PEtab's likelihood on a compiled
symbolic system), this maps the problem onto igbt's own study format, which every method (M1–M6),
the dataset directory and the service take:

* each simulation condition is an experiment: numeric initial states, the constants whose value
  differs between conditions, and the piecewise-constant inputs (``u = Σ_k piecewise(u__v{k},
  (time >= u__s{k}) && (time < u__e{k}), 0)``, the pieces set per condition);
* estimated parameters are ModelSpec parameters (linear bounds, the nominal value), fixed
  parameters and other model quantities are constants (or rates when they depend on θ);
* observables are outputs (their observable parameters substituted); σ = a + b·observable with
  numbers a, b is the study's noise model, a numeric σ per measurement the ``sigma`` column.

What an igbt study cannot express is refused with :class:`PetabImportError` naming the table row
or SBML element (``igbt petab llh`` still evaluates most of it): estimated noise parameters,
log/log10 observable transformations, initial states that depend on θ, lin-scaled parameters with
a lower bound ≤ 0, explicit time other than a piecewise-constant input, observable parameters that
differ between measurements of one observable. Never a silently different problem.
"""

from __future__ import annotations

import math
import re
import statistics
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import sympy as sp

from igbt_core.errors import IgbtError
from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement
from igbt_core.models.expr import ModelTextPrinter
from igbt_core.models.spec import ModelSpec, Parameter, State, name_fault
from igbt_core.petab.problem import PetabTables
from igbt_core.petab.sbml import TIME, PetabImportError
from igbt_core.simulate.experiment import Experiment

__all__ = ["ImportedStudy", "import_study"]

_LLH_TOO = "(igbt petab llh evaluates it; an igbt study cannot express it)"
#: method defaults written to study.json (a small problem: a modest screening budget)
METHOD_DEFAULTS = {"n_sim": 200, "n_best": 10, "n_ref": 3, "max_nfev": 100, "seed": 0, "m_id": "computed"}


@dataclass(frozen=True)
class ImportedStudy:
    """A PEtab problem as an igbt study. ``names`` maps each PEtab/SBML id that had to be renamed
    (igbt's name rules, docs/models.md) to its igbt name."""

    model: ModelSpec
    config: StudyConfig
    experiments: tuple[Experiment, ...]
    measurements: tuple[Measurement, ...]
    names: dict[str, str]

    def study_json(self) -> dict[str, Any]:
        """``study.json``: the noise model and the method settings, in the format both
        ``StudyConfig.from_json(data, model=…)`` and the service's study config take (add
        ``"model"`` for the latter)."""
        return {"noise": self.config.noise.to_dict(), **METHOD_DEFAULTS}


class _Printer(ModelTextPrinter):
    """sympy → igbt's expression language (``+ - * / **``, exp, log, sqrt, tanh, abs, min, max)."""

    def __init__(self, names: dict[str, str]) -> None:
        super().__init__({"full_prec": True})
        self.names = names

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        return self.names[expr.name]

    def _print_Float(self, expr: sp.Float) -> str:
        return repr(float(expr))

    def _print_Exp1(self, expr: Any) -> str:
        return repr(math.e)

    def _print_Pi(self, expr: Any) -> str:
        return repr(math.pi)

    def _print_Function(self, expr: Any) -> str:
        raise PetabImportError(f"uses {type(expr).__name__}, which igbt's model format does not have", field="model")


_ALLOWED = (sp.exp, sp.log, sp.tanh, sp.Abs, sp.Min, sp.Max)


def _text(expr: sp.Expr, names: dict[str, str], where: str) -> str:
    bad = sorted({type(f).__name__ for f in expr.atoms(sp.Function) if not isinstance(f, _ALLOWED)})
    if bad:
        raise PetabImportError(f"uses {', '.join(bad)}, which igbt's model format does not have", field=where)
    if TIME in expr.free_symbols:
        raise PetabImportError(f"uses time explicitly (not as a piecewise-constant input) {_LLH_TOO}", field=where)
    return str(_Printer(names).doprint(expr))


def _igbt_names(ids: list[str]) -> dict[str, str]:
    """Each id itself when igbt accepts it as a name, else a legal unique replacement."""
    out: dict[str, str] = {}
    taken = {i for i in ids if name_fault(i) is None}
    for i in ids:
        if name_fault(i) is None:
            out[i] = i
            continue
        base = re.sub(r"[^A-Za-z0-9_]", "_", i)
        base = base if base[:1].isalpha() else "p" + base
        base = base[:34]
        cand, k = base, 1
        while cand in taken or name_fault(cand) is not None:
            cand, k = f"{base}_{k}", k + 1
        taken.add(cand)
        out[i] = cand
    return out


class _Mapper:
    """One pass from the read tables to the study (see :func:`import_study`)."""

    def __init__(self, t: PetabTables) -> None:
        self.t = t
        self.problem = t.petab_problem
        self.model = t.sbml
        self.conditions = t.condition_ids
        self.per_cond = {c: t.condition_values(self.problem, c) for c in self.conditions}
        self.theta = set(t.theta_symbols)

    # -------------------------------------------------------------- parameters
    def parameters(self) -> list[Parameter]:
        out = []
        for i, pid in enumerate(self.t.parameter_ids):
            lo, hi, nom = float(self.t.lower[i]), float(self.t.upper[i]), float(self.t.nominal[i])
            if lo <= 0:
                raise PetabImportError(
                    f"lowerBound {lo:g} ≤ 0: igbt estimates on log10 scales, which need positive bounds {_LLH_TOO}",
                    field=f"parameter_table[{pid}]")
            out.append(Parameter(name=pid, lower=lo, upper=hi, nominal=nom if lo <= nom <= hi else None,
                                 description=f"PEtab parameter {pid} (parameterScale {self.t.scales[i]})"))
        return out

    # -------------------------------------------------------------- observables
    def observables(self) -> tuple[dict[str, sp.Expr], dict[str, list[sp.Expr]]]:
        """Output expressions per observable, and σ expressions (of the symbol ``__y``) per row."""
        from petab.v1 import split_parameter_replacement_list
        from petab.v1.math import sympify_petab

        obs = self.problem.observable_df
        meas = self.problem.measurement_df.reset_index(drop=True)
        outputs: dict[str, sp.Expr] = {}
        sigmas: dict[str, list[sp.Expr]] = {}
        y = sp.Symbol("__y", real=True)
        for oid, row in obs.iterrows():
            oid = str(oid)
            where = f"observable_table[{oid}]"
            tr = str(row.get("observableTransformation", "lin") or "lin")
            if tr not in ("lin", "nan", ""):
                raise PetabImportError(f"observableTransformation {tr!r} {_LLH_TOO}", field=where)
            dist = str(row.get("noiseDistribution", "normal") or "normal")
            if dist not in ("normal", "nan", ""):
                raise PetabImportError(f"noiseDistribution {dist!r} is not imported (only normal)", field=where)
            h = sympify_petab(row["observableFormula"])
            noise = sympify_petab(row["noiseFormula"])
            if not isinstance(h, sp.Expr) or not isinstance(noise, sp.Expr):
                raise PetabImportError("is not a numeric expression", field=where)
            noise = noise.xreplace({sp.Symbol(oid, real=True): y})
            rows = meas.index[meas["observableId"] == oid]
            if len(rows) == 0:
                continue  # an observable without measurements: not an output
            keys = {self._overrides(meas, r, "observableParameters") for r in rows}
            if len(keys) > 1:
                raise PetabImportError(
                    f"observable {oid!r}: its observableParameters differ between measurements; one igbt output "
                    f"has one formula {_LLH_TOO}", field=f"measurement_table[{rows[0]}].observableParameters")
            values = split_parameter_replacement_list(meas.at[rows[0], "observableParameters"]) \
                if "observableParameters" in meas else []
            subs = {sp.Symbol(f"observableParameter{i + 1}_{oid}", real=True):
                    self.t.value(v, f"measurement_table[{rows[0]}].observableParameters") for i, v in enumerate(values)}
            outputs[oid] = self._model_expr(h.xreplace(subs), f"{where}.observableFormula")
            sig = []
            for r in rows:
                nvals = split_parameter_replacement_list(meas.at[r, "noiseParameters"]) if "noiseParameters" in meas \
                    else []
                nsubs = {sp.Symbol(f"noiseParameter{i + 1}_{oid}", real=True):
                         self.t.value(v, f"measurement_table[{r}].noiseParameters") for i, v in enumerate(nvals)}
                # σ of the observable: its id, or its formula repeated (igbt's |y| is PEtab's abs(formula))
                s = noise.xreplace(subs).xreplace({h.xreplace(subs): y}).xreplace({sp.Abs(y): y})
                s = s.xreplace(nsubs).xreplace(self.t.fixed)
                if s.free_symbols & self.theta:
                    in_formula = noise.free_symbols & self.theta
                    raise PetabImportError(
                        f"σ uses estimated parameters {sorted(map(str, s.free_symbols & self.theta))} {_LLH_TOO}",
                        field=f"{where}.noiseFormula" if in_formula else f"measurement_table[{r}].noiseParameters")
                if s.free_symbols - {y}:
                    raise PetabImportError(
                        f"σ uses {sorted(map(str, s.free_symbols - {y}))}: igbt's σ is a + b·y of the output alone "
                        f"{_LLH_TOO}", field=f"{where}.noiseFormula")
                sig.append(s)
            sigmas[oid] = sig
        return outputs, sigmas

    @staticmethod
    def _overrides(meas: Any, r: int, col: str) -> str:
        return str(meas.at[r, col]) if col in meas else ""

    def _model_expr(self, expr: sp.Expr, where: str) -> sp.Expr:
        """An expression in model quantities: assignment rules and fixed parameters substituted."""
        e = expr.xreplace(self.model.assignments).xreplace(self.t.fixed)
        known = set(self.model.entities) | set(self.model.states) | set(self.model.inputs) | self.theta | {TIME}
        left = e.free_symbols - known
        if left:
            raise PetabImportError(f"uses {sorted(map(str, left))}, which have no value", field=where)
        return e

    # -------------------------------------------------------------- noise
    def noise(self, sigmas: dict[str, list[sp.Expr]]) -> tuple[NoiseModel, dict[str, list[float | None]]]:
        """igbt's σ = a·|y| + b per output, and a numeric σ per row where the rows' σ differ."""
        y = sp.Symbol("__y", real=True)
        a: dict[str, float] = {}
        b: dict[str, float] = {}
        per_row: dict[str, list[float | None]] = {}
        for oid, sig in sigmas.items():
            where = f"observable_table[{oid}].noiseFormula"
            forms = set()
            for s in sig:
                poly = sp.Poly(sp.expand(s), y) if s.has(y) else None
                if poly is not None and (poly.degree() > 1 or not all(c.is_Number for c in poly.all_coeffs())):
                    raise PetabImportError(f"σ = {s} is not a + b·{oid} with numbers a, b {_LLH_TOO}", field=where)
                c1, c0 = (poly.all_coeffs() if poly.degree() == 1 else [0, poly.all_coeffs()[0]]) if poly else (0, s)
                if float(c0) < 0 or float(c1) < 0 or float(c0) + float(c1) <= 0:
                    raise PetabImportError(f"σ = {s}: igbt's a, b must be ≥ 0 and not both 0", field=where)
                forms.add((float(c0), float(c1)))
            if len(forms) == 1:
                (b[oid], a[oid]), = forms
                per_row[oid] = [None] * len(sig)
            elif all(c1 == 0 for _, c1 in forms):  # numeric σ that differ: the measurement's own σ
                values = [float(s) for s in sig]
                a[oid], b[oid] = 0.0, statistics.median(values)
                per_row[oid] = list(values)
            else:
                raise PetabImportError(f"σ = a + b·{oid} with a, b that differ between measurements {_LLH_TOO}",
                                       field=where)
        return NoiseModel(a=a, b=b), per_row

    # -------------------------------------------------------------- quantities
    def quantities(self, used: set[sp.Symbol]) -> tuple[dict[sp.Symbol, float], dict[sp.Symbol, sp.Expr],
                                                         dict[str, dict[sp.Symbol, float]]]:
        """The entities ``used``: constants (default, and per-condition values where they differ)
        and rates (expressions of θ; an indicator constant per condition where they differ)."""
        constants: dict[sp.Symbol, float] = {}
        rates: dict[sp.Symbol, sp.Expr] = {}
        per_exp: dict[str, dict[sp.Symbol, float]] = {c: {} for c in self.conditions}
        for s in sorted(used, key=str):
            vals = [self.per_cond[c][s] for c in self.conditions]
            if all(v == s for v in vals) and s in self.theta:
                continue  # an estimated parameter itself
            if all(v.is_Number for v in vals):
                constants[s] = float(vals[0])
                for c, v in zip(self.conditions, vals, strict=True):
                    if float(v) != constants[s]:
                        per_exp[c][s] = float(v)
            elif all(v == vals[0] for v in vals):
                rates[s] = vals[0]
            else:
                ind = {c: sp.Symbol(f"cond_{i + 1}", real=True) for i, c in enumerate(self.conditions)}
                for c in self.conditions:
                    constants.setdefault(ind[c], 0.0)
                    for c2 in self.conditions:
                        per_exp[c2][ind[c]] = 1.0 if c2 == c else 0.0
                rates[s] = sp.Add(*[ind[c] * v for c, v in zip(self.conditions, vals, strict=True)])
        return constants, rates, per_exp

    def initial_states(self) -> dict[str, dict[sp.Symbol, float]]:
        out: dict[str, dict[sp.Symbol, float]] = {}
        for c in self.conditions:
            out[c] = {}
            for s in self.model.states:
                v = self.per_cond[c][s]
                if not v.is_Number:
                    raise PetabImportError(
                        f"the initial value of {s} in condition {c!r} depends on estimated parameters "
                        f"({sorted(map(str, v.free_symbols))}); igbt's initial states are numbers {_LLH_TOO}",
                        field=f"species[{s}]" if str(s) in self.model.species else f"parameter[{s}]")
                out[c][s] = float(v)
        return out


def import_study(yaml_path: str | Path, *, name: str | None = None) -> ImportedStudy:
    """Map the PEtab v1 problem ``yaml_path`` onto an igbt study, or raise
    :class:`PetabImportError` naming the table row or SBML element that does not map."""
    t = PetabTables(yaml_path)
    m = _Mapper(t)
    model = t.sbml
    parameters = m.parameters()
    for s, rhs in model.rhs.items():
        if TIME in rhs.free_symbols:
            raise PetabImportError(f"the derivative of {s} uses time (not as a piecewise-constant input) {_LLH_TOO}",
                                   field=f"state[{s}]")
    outputs, sigmas = m.observables()
    noise, row_sigma = m.noise(sigmas)
    used: set[sp.Symbol] = set()
    for e in [*model.rhs.values(), *outputs.values()]:
        used |= {s for s in e.free_symbols if isinstance(s, sp.Symbol)}
    entities = {s for s in used if s in model.entities}
    # rates may use other entities (an initial assignment k2 = 2·k1): resolved per condition already
    constants, rates, per_exp = m.quantities(entities)
    x0 = m.initial_states()
    ids = [str(s) for s in model.states] + list(t.parameter_ids) + [str(u) for u in model.inputs] + \
        [str(s) for s in constants] + [str(s) for s in rates] + list(outputs)
    names = _igbt_names(list(dict.fromkeys(ids)))
    rename = {k: v for k, v in names.items() if k != v}
    for s, e in rates.items():
        if not e.free_symbols <= set(t.theta_symbols) | set(constants):
            raise PetabImportError("depends on quantities that have no value", field=f"parameter[{s}]")
    states = tuple(State(name=names[str(s)], nonnegative=False, description=f"SBML {s}") for s in model.states)
    params = tuple(replace(p, name=names[p.name]) for p in parameters)
    try:
        spec = ModelSpec(
            name=_model_name(name or t.yaml_path.stem),
            description=f"imported from the PEtab problem {t.yaml_path.name}",
            states=states,
            parameters=params,
            inputs=tuple(names[str(u)] for u in model.inputs),
            constants={names[str(s)]: v for s, v in constants.items()},
            rates={names[str(s)]: _text(e, names, f"parameter[{s}]") for s, e in rates.items()},
            derivatives={names[str(s)]: _text(model.rhs[s], names, f"state[{s}]") for s in model.states},
            outputs={names[o]: _text(e, names, f"observable_table[{o}].observableFormula")
                     for o, e in outputs.items()},
        ).validate()
        noise = NoiseModel(a={names[o]: v for o, v in noise.a.items()}, b={names[o]: v for o, v in noise.b.items()})
        config = StudyConfig.from_json({k: v for k, v in METHOD_DEFAULTS.items()} | {"noise": noise.to_dict()},
                                       model=spec)
    except PetabImportError:
        raise
    except IgbtError as exc:
        raise PetabImportError(f"the mapped model is not valid: {exc.message}", field=f"model.{exc.field}") from None
    experiments = []
    meas = t.petab_problem.measurement_df.reset_index(drop=True)
    for c in t.condition_ids:
        rows = meas[meas["simulationConditionId"] == c]
        pieces = t.input_pieces(m.per_cond[c], c)
        experiments.append(Experiment(
            id=c,
            initial_state={names[str(s)]: v for s, v in x0[c].items()},
            inputs={names[u]: p for u, p in pieces.items() if p},
            constants={names[str(s)]: v for s, v in per_exp[c].items()},
            t_end=max(float(rows["time"].max()), 1e-6),
        ))
    measurements = []
    position = {oid: 0 for oid in row_sigma}
    for _, row in meas.iterrows():
        oid = str(row["observableId"])
        if oid not in row_sigma:
            raise PetabImportError(f"names observable {oid!r}, which is not in the observable table",
                                   field="measurement_table.observableId")
        sigma = row_sigma[oid][position[oid]]
        position[oid] += 1
        measurements.append(Measurement(str(row["simulationConditionId"]), float(row["time"]), names[oid],
                                        float(row["measurement"]), sigma))
    return ImportedStudy(spec, config, tuple(experiments), tuple(measurements), rename)


def _model_name(stem: str) -> str:
    text = re.sub(r"[^A-Za-z0-9_]", "_", stem)[:40]
    return text if text[:1].isalpha() else "petab_" + text[:34]
