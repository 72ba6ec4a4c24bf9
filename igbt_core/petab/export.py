"""An igbt study as a PEtab v1 problem: SBML (L3V2, written with libsbml), four TSV tables, a YAML.

What is written (docs/petab.md, "Export"):

* **States** are SBML species with ``hasOnlySubstanceUnits=true`` in one compartment of size 1,
  each with a rate rule (its igbt derivative), so the species' value is the igbt state itself.
  Their initial values are condition-table columns (masses; concentrations given in an
  experiment are converted with its volume, as igbt does).
* **Named rates** are parameters (``constant=false``) with assignment rules, in the spec's order.
  A rate that shares its name with an output (``c_S = m_S/V`` in ``fedbatch``) has the SBML id
  ``<rate>__rate``: PEtab's observable ids must not shadow model entities.
* **θ** are constant parameters; their parameter-table rows carry the prior bounds,
  ``parameterScale = log10`` (igbt estimates in log10) and the given vector as ``nominalValue``.
* **Constants** are constant parameters with the model's defaults; a constant that an experiment
  overrides is a condition-table column.
* **Inputs** (the encoding shared with the importer, keep it exactly): input ``u`` is a parameter
  (``constant=false``) with the assignment rule
  ``u = piecewise(u__v1, (time >= u__s1) && (time < u__e1), 0) + … + piecewise(u__vK, …)``, one
  term per piece, ``K`` the largest piece count over the experiments. ``u__s{k}``, ``u__e{k}``,
  ``u__v{k}`` are condition-table columns (unused pieces: 0, 0, 0). igbt's input is 0 outside its
  pieces and overlapping pieces add up; the sum reproduces that.
* **Observables** have the output's name as ``observableId`` and its formula.
* **Noise**: ``noise="data"`` (default) is igbt's objective: σ = a·|y^M| + b evaluated at each
  measured value (or the measurement's own σ), written as the row's numeric ``noiseParameters``
  with ``noiseFormula = noiseParameter1_<output>``; then PEtab's
  ``llh = −½ Σ log(2πσ²) − ½ Φ`` with igbt's Φ exactly. ``noise="simulated"`` writes
  ``noiseFormula = b + a*abs(<the observable's formula>)``, σ at the simulated value (PEtab's usual
  form; PEtab v1's linter refuses the observable's id inside its own noise formula).

Only ``fit`` experiments with measurements are exported (igbt's objective uses those only).
Formulas are printed from the parsed sympy expressions (never from the user's text) in the infix
syntax that libsbml's L3 parser and PEtab's grammar share (``^``, ``ln``, ``abs``, ``min``, ``max``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from igbt_core.errors import IgbtError
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement
from igbt_core.models.expr import ModelTextPrinter, parse_expression
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.experiment import Experiment, initial_state_vector

__all__ = [
    "ExportedProblem", "NOISE_MODES", "PetabExportError", "export_study", "formula",
    "observable_id", "piece_ids", "rate_id",
]

COMPARTMENT = "igbt_compartment"
NOISE_MODES = ("data", "simulated")
#: names that SBML's L3 infix syntax or PEtab's grammar read as something else than a model quantity
_RESERVED = frozenset({"time", "pi", "e", "exponentiale", "avogadro", "true", "false", "inf", "infinity",
                       "nan", "notanumber", "ln", "log", "log10", "log2", "exp", "abs", "sqrt", "min", "max",
                       "piecewise", "and", "or", "not", "xor"})
_PETAB_ID = re.compile(r"^[A-Za-z_]\w*$")


class PetabExportError(IgbtError):
    """A study that cannot be written as a PEtab problem; ``field`` names the input at fault."""


@dataclass(frozen=True)
class ExportedProblem:
    """The files written by :func:`export_study` and what they hold."""

    directory: Path
    yaml: Path
    sbml: Path
    condition_table: Path
    observable_table: Path
    measurement_table: Path
    parameter_table: Path
    condition_ids: dict[str, str]  # igbt experiment id -> PEtab conditionId
    observable_ids: dict[str, str]  # igbt output -> PEtab observableId
    pieces: dict[str, int]  # igbt input -> K, its number of piece terms
    nominal: dict[str, float]  # θ written as nominalValue (linear scale)
    n_measurements: int
    noise: str


def piece_ids(name: str, k: int) -> tuple[str, str, str]:
    """The SBML ids of piece ``k`` (from 1) of input ``name``: start, end and value."""
    return f"{name}__s{k}", f"{name}__e{k}", f"{name}__v{k}"


def observable_id(output: str) -> str:
    return output


def rate_id(spec: ModelSpec, rate: str) -> str:
    """The SBML id of a named rate: its name, or ``<rate>__rate`` where an output has that name."""
    return f"{rate}__rate" if rate in spec.outputs else rate


# ------------------------------------------------------------------------------------------ formulas
class _Printer(ModelTextPrinter):
    """sympy → the infix syntax shared by libsbml's ``parseL3Formula`` and PEtab's grammar."""

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:
        base, exp = expr.as_base_exp()
        return f"({self._print(base)})^({self._print(exp)})"

    def _print_Rational(self, expr: sp.Rational) -> str:
        return f"({expr.p}/{expr.q})" if expr.q != 1 else str(expr.p)

    def _print_Float(self, expr: sp.Float) -> str:
        return repr(float(expr))

    def _print_Exp1(self, expr: sp.Basic) -> str:
        return "exp(1)"

    def _print_Pi(self, expr: sp.Basic) -> str:
        return "pi"

    def _print_log(self, expr: sp.log) -> str:
        return f"ln({self._print(expr.args[0])})"


_SUPPORTED = (sp.Symbol, sp.Number, sp.Add, sp.Mul, sp.Pow, sp.exp, sp.log, sp.tanh, sp.Abs, sp.Min, sp.Max,
              sp.core.numbers.Exp1, sp.core.numbers.Pi)


def formula(expr: sp.Expr, where: str = "") -> str:
    """``expr`` as infix text for SBML (L3 parser) and PEtab; unsupported nodes name ``where``."""
    for node in sp.preorder_traversal(expr):
        if not isinstance(node, _SUPPORTED):
            raise PetabExportError(f"uses {type(node).__name__}, which the export does not write", field=where)
    return str(_Printer().doprint(expr))


# ------------------------------------------------------------------------------------------ checks
def _check_names(spec: ModelSpec, K: Mapping[str, int]) -> None:
    ids: dict[str, str] = {COMPARTMENT: "the compartment"}
    groups = [("states", spec.state_names), ("parameters", spec.parameter_names), ("inputs", spec.inputs),
              ("constants", tuple(spec.constants)), ("rates", tuple(rate_id(spec, r) for r in spec.rates))]
    for group, names in groups:
        for name in names:
            if name.lower() in _RESERVED:
                raise PetabExportError(f"{name!r} means something else in SBML/PEtab formulas; rename it",
                                       field=f"model.{group}.{name}")
            if name in ids:
                raise PetabExportError(f"clashes with {ids[name]}", field=f"model.{group}.{name}")
            ids[name] = f"model.{group}.{name}"
    for u, k_max in K.items():
        for k in range(1, k_max + 1):
            for pid in piece_ids(u, k):
                if pid in ids:
                    raise PetabExportError(f"clashes with the input encoding's {pid!r}", field=ids[pid])
    for out in spec.output_names:
        oid = observable_id(out)
        if oid in ids:
            raise PetabExportError(f"clashes with the observable id {oid!r}", field=ids[oid])


def _theta(spec: ModelSpec, parameters: Mapping[str, float] | None) -> dict[str, float]:
    given = dict(parameters or {})
    for name in given:
        if name not in spec.parameter_names:
            raise PetabExportError("is not a parameter of the model", field=f"parameters.{name}")
    theta: dict[str, float] = {}
    for p in spec.parameters:
        value = given.get(p.name, p.nominal)
        if value is None:
            raise PetabExportError("no value given (and the model has no nominal value)", field=f"parameters.{p.name}")
        v = float(value)
        if not math.isfinite(v) or not (p.lower <= v <= p.upper):
            raise PetabExportError(f"{v} is not within the prior bounds [{p.lower}, {p.upper}]",
                                   field=f"parameters.{p.name}")
        theta[p.name] = v
    return theta


def _condition_ids(experiments: Sequence[Experiment]) -> dict[str, str]:
    out: dict[str, str] = {}
    for e in experiments:
        cid = e.id if _PETAB_ID.match(e.id) else "c_" + re.sub(r"\W", "_", e.id)
        while cid in out.values():
            cid += "_"
        out[e.id] = cid
    return out


def _sigma(noise: NoiseModel, m: Measurement, k: int) -> float:
    if m.sigma is not None:
        return float(m.sigma)
    if m.output not in noise.outputs:
        raise PetabExportError("no noise model for this output and no sigma given", field=f"measurements[{k}].output")
    s = float(noise.sigma(m.output, np.array([m.value]))[0])
    if not (math.isfinite(s) and s > 0):
        raise PetabExportError(f"sigma {s} is not positive", field=f"measurements[{k}]")
    return s


# ------------------------------------------------------------------------------------------ SBML
def _sbml(spec: ModelSpec, theta: Mapping[str, float], K: Mapping[str, int], x0_first: Any) -> str:
    import libsbml

    doc = libsbml.SBMLDocument(3, 2)
    model = doc.createModel()
    model.setId(re.sub(r"\W", "_", spec.name) if _PETAB_ID.match(re.sub(r"\W", "_", spec.name)) else "igbt_model")
    c = model.createCompartment()
    c.setId(COMPARTMENT)
    c.setSize(1.0)
    c.setConstant(True)
    c.setSpatialDimensions(3.0)

    def parameter(pid: str, value: float, constant: bool) -> None:
        p = model.createParameter()
        p.setId(pid)
        p.setValue(float(value))
        p.setConstant(constant)

    def set_math(rule: Any, text: str, where: str) -> None:
        ast = libsbml.parseL3Formula(text)
        if ast is None or rule.setMath(ast) != libsbml.LIBSBML_OPERATION_SUCCESS:
            raise PetabExportError(f"libsbml could not read the formula ({libsbml.getLastParseL3Error()})",
                                   field=where)

    symbols = _symbols(spec)
    for name in spec.parameter_names:
        parameter(name, theta[name], True)
    for name, value in spec.constants.items():
        parameter(name, value, True)
    for u in spec.inputs:
        parameter(u, 0.0, False)
        terms = []
        for k in range(1, K[u] + 1):
            s, e, v = piece_ids(u, k)
            for pid in (s, e, v):
                parameter(pid, 0.0, True)
            terms.append(f"piecewise({v}, (time >= {s}) && (time < {e}), 0)")
        rule = model.createAssignmentRule()
        rule.setVariable(u)
        set_math(rule, " + ".join(terms) if terms else "0", f"model.inputs.{u}")
    for name, text in spec.rates.items():
        where = f"model.rates.{name}"
        parameter(rate_id(spec, name), 0.0, False)
        rule = model.createAssignmentRule()
        rule.setVariable(rate_id(spec, name))
        set_math(rule, formula(parse_expression(text, symbols, field=where), where), where)
        symbols[name] = sp.Symbol(rate_id(spec, name), real=True)
    for state, x0 in zip(spec.states, x0_first, strict=True):
        sp_ = model.createSpecies()
        sp_.setId(state.name)
        sp_.setCompartment(COMPARTMENT)
        sp_.setInitialAmount(float(x0))
        sp_.setHasOnlySubstanceUnits(True)
        sp_.setBoundaryCondition(False)
        sp_.setConstant(False)
        where = f"model.derivatives.{state.name}"
        rule = model.createRateRule()
        rule.setVariable(state.name)
        set_math(rule, formula(parse_expression(spec.derivatives[state.name], symbols, field=where), where), where)
    if doc.getNumErrors(libsbml.LIBSBML_SEV_ERROR):
        raise PetabExportError(doc.getErrorLog().toString().strip()[:300], field="model")
    return str(libsbml.writeSBMLToString(doc))


def _symbols(spec: ModelSpec) -> dict[str, sp.Symbol]:
    """Every name of the model as a plain symbol (rates are added as they are written)."""
    names = [*spec.state_names, *spec.parameter_names, *spec.inputs, *spec.constants]
    return {n: sp.Symbol(n, real=True) for n in names}


def _output_formulas(spec: ModelSpec) -> dict[str, str]:
    symbols = _symbols(spec)
    symbols.update({r: sp.Symbol(rate_id(spec, r), real=True) for r in spec.rates})
    return {
        out: formula(parse_expression(text, symbols, field=f"model.outputs.{out}"), f"model.outputs.{out}")
        for out, text in spec.outputs.items()
    }


# ------------------------------------------------------------------------------------------ export
def export_study(
    out_dir: str | Path,
    model: ModelSpec,
    experiments: Sequence[Experiment],
    measurements: Sequence[Measurement],
    noise: NoiseModel,
    parameters: Mapping[str, float] | None = None,
    *,
    noise_mode: str = "data",
) -> ExportedProblem:
    """Write the study as a PEtab v1 problem in ``out_dir`` (see the module docstring).

    ``parameters``: θ on the linear scale (default: each parameter's ``nominal``); unknown names,
    missing values and values outside the prior bounds raise :class:`PetabExportError`.
    """
    import pandas as pd
    import petab.v1 as petab
    import yaml

    if noise_mode not in NOISE_MODES:
        raise PetabExportError(f"must be one of {', '.join(NOISE_MODES)}", field="noise_mode")
    theta = _theta(model, parameters)
    by_exp: dict[str, list[tuple[int, Measurement]]] = {e.id: [] for e in experiments}
    for k, m in enumerate(measurements):
        if m.experiment_id not in by_exp:
            raise PetabExportError(f"unknown experiment {m.experiment_id!r}", field=f"measurements[{k}].experiment_id")
        if m.output not in model.output_names:
            raise PetabExportError(f"unknown output {m.output!r}", field=f"measurements[{k}].output")
        by_exp[m.experiment_id].append((k, m))
    exps = [e for e in experiments if e.role == "fit" and by_exp[e.id]]
    if not exps:
        raise PetabExportError("no fit experiment has measurements", field="measurements")
    system = model.to_symbolic()
    for e in exps:
        if e.t0 != 0.0:
            raise PetabExportError("PEtab simulations start at time 0", field=f"experiments[{e.id}].t0")
        if getattr(e, "withdrawals", ()):  # a jump in the states: PEtab v1 needs SBML events for that
            raise PetabExportError("sample withdrawals are not exported (they need SBML events)",
                                   field=f"experiments[{e.id}].withdrawals")
        for name in e.inputs:
            if name not in model.inputs:
                raise PetabExportError("the model has no such input", field=f"experiments[{e.id}].inputs.{name}")
        for name in e.constants:
            if name not in model.constants:
                raise PetabExportError("the model has no such constant", field=f"experiments[{e.id}].constants.{name}")
    K = {u: max(len(e.inputs.get(u, ())) for e in exps) for u in model.inputs}
    _check_names(model, K)
    x0 = {e.id: initial_state_vector(system, e) for e in exps}
    cids = _condition_ids(exps)
    oids = {out: observable_id(out) for out in model.output_names}

    sbml_text = _sbml(model, theta, K, x0[exps[0].id])

    # condition table: initial states, overridden constants, input pieces
    overridden = [c for c in model.constants if any(c in e.constants for e in exps)]
    rows = []
    for e in exps:
        row: dict[str, Any] = {"conditionId": cids[e.id], "conditionName": e.id}
        row.update({s: float(v) for s, v in zip(model.state_names, x0[e.id], strict=True)})
        row.update({c: float(e.constants.get(c, model.constants[c])) for c in overridden})
        for u in model.inputs:
            pieces = list(e.inputs.get(u, ()))
            for k in range(1, K[u] + 1):
                a, b, v = (float(z) for z in pieces[k - 1]) if k <= len(pieces) else (0.0, 0.0, 0.0)
                s_id, e_id, v_id = piece_ids(u, k)
                row.update({s_id: a, e_id: b, v_id: v})
        rows.append(row)
    conditions = pd.DataFrame(rows).set_index("conditionId")

    # observable table
    h = _output_formulas(model)
    own_sigma = {out: any(m.sigma is not None for ms in by_exp.values() for _, m in ms if m.output == out)
                 for out in model.output_names}
    obs_rows = []
    for out in model.output_names:
        oid = oids[out]
        if noise_mode == "data":
            nf = f"noiseParameter1_{oid}"
        elif own_sigma[out] or out not in noise.outputs:
            nf = f"noiseParameter1_{oid} + noiseParameter2_{oid}*abs({h[out]})"
        else:  # PEtab v1's linter does not accept the observable's id in its noise formula
            nf = f"{noise.b[out]!r} + {noise.a[out]!r}*abs({h[out]})"
        obs_rows.append({"observableId": oid, "observableName": out, "observableFormula": h[out],
                         "observableTransformation": "lin", "noiseFormula": nf, "noiseDistribution": "normal"})
    observables = pd.DataFrame(obs_rows).set_index("observableId")

    # measurement table
    meas_rows = []
    for e in exps:
        for k, m in sorted(by_exp[e.id], key=lambda km: (km[1].t, model.output_names.index(km[1].output))):
            row = {"observableId": oids[m.output], "simulationConditionId": cids[e.id], "time": float(m.t),
                   "measurement": float(m.value)}
            if noise_mode == "data":
                row["noiseParameters"] = repr(_sigma(noise, m, k))
            elif own_sigma[m.output] or m.output not in noise.outputs:
                if m.sigma is not None:
                    row["noiseParameters"] = f"{float(m.sigma)!r};0.0"
                elif m.output in noise.outputs:
                    row["noiseParameters"] = f"{noise.b[m.output]!r};{noise.a[m.output]!r}"
                else:
                    raise PetabExportError("no noise model for this output and no sigma given",
                                           field=f"measurements[{k}].output")
            meas_rows.append(row)
    mdf = pd.DataFrame(meas_rows)
    if "noiseParameters" in mdf:
        mdf["noiseParameters"] = mdf["noiseParameters"].fillna("")

    # parameter table
    par_rows = [{"parameterId": p.name, "parameterName": p.name, "parameterScale": "log10",
                 "lowerBound": float(p.lower), "upperBound": float(p.upper), "nominalValue": theta[p.name],
                 "estimate": 1} for p in model.parameters]
    parameters_df = pd.DataFrame(par_rows).set_index("parameterId")

    # everything is built: only now is anything written
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    stem = re.sub(r"\W", "_", model.name)
    files = {k: root / f"{k}_{stem}.tsv" for k in ("conditions", "observables", "measurements", "parameters")}
    sbml_path = root / f"model_{stem}.xml"
    sbml_path.write_text(sbml_text)
    petab.write_condition_df(conditions, files["conditions"])
    petab.write_observable_df(observables, files["observables"])
    petab.write_measurement_df(mdf, files["measurements"])
    petab.write_parameter_df(parameters_df, files["parameters"])
    yaml_path = root / f"{stem}.yaml"
    yaml_path.write_text(yaml.safe_dump({
        "format_version": 1,
        "parameter_file": files["parameters"].name,
        "problems": [{
            "sbml_files": [sbml_path.name],
            "condition_files": [files["conditions"].name],
            "measurement_files": [files["measurements"].name],
            "observable_files": [files["observables"].name],
        }],
    }, sort_keys=False))
    return ExportedProblem(
        directory=root, yaml=yaml_path, sbml=sbml_path, condition_table=files["conditions"],
        observable_table=files["observables"], measurement_table=files["measurements"],
        parameter_table=files["parameters"], condition_ids=cids, observable_ids=oids, pieces=K,
        nominal=theta, n_measurements=len(meas_rows), noise=noise_mode,
    )
