"""An SBML model (libsbml + sbmlmath, never string parsing) as sympy: states, rates, entities.

The result is autonomous-ODE material for igbt's simulator: species and rate-rule targets are
states with their right-hand sides; constant parameters, compartments and species' initial values
are *entities* whose values the PEtab tables decide per condition; assignment rules are
substituted. Anything this module does not translate raises :class:`PetabImportError` naming the
SBML element.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import sympy as sp

from igbt_core.errors import IgbtError

__all__ = ["InputPiece", "PetabImportError", "SbmlModel", "TIME", "read_sbml"]

TIME = sp.Symbol("time", real=True)  # SBML's csymbol time: igbt integrates it as an extra state


class PetabImportError(IgbtError):
    """A PEtab problem (or its SBML model) uses something igbt does not import."""


@dataclass(frozen=True)
class InputPiece:
    """One term ``v · [s ≤ time < e]`` of a piecewise-constant input (each a number or an entity)."""

    start: sp.Expr
    end: sp.Expr
    value: sp.Expr


@dataclass(frozen=True)
class SbmlModel:
    """The translated model. Every symbol is ``sp.Symbol(sbml_id, real=True)``."""

    states: tuple[sp.Symbol, ...]  # species (amount or concentration as in SBML) and rate-rule targets
    rhs: dict[sp.Symbol, sp.Expr]  # d state/dt, assignment rules substituted (may contain TIME)
    initial: dict[sp.Symbol, sp.Expr]  # the state's value at t = 0 in terms of entities
    entities: dict[sp.Symbol, sp.Expr]  # constant parameters/compartments: default value (may use entities)
    assignments: dict[sp.Symbol, sp.Expr]  # assignment-rule targets, fully substituted
    species: frozenset[str]  # ids of species (condition tables may set their initial values)
    # piecewise-constant time inputs: an assignment rule Σ piecewise(v_k, s_k <= time < e_k, 0)
    inputs: dict[sp.Symbol, tuple[InputPiece, ...]] = field(default_factory=dict)


def _libsbml():  # type: ignore[no-untyped-def]
    import libsbml

    return libsbml


def _math(obj: object, where: str, *, allow_piecewise: bool = False) -> sp.Expr:
    from sbmlmath import sbml_math_to_sympy
    from sbmlmath.csymbol import TimeSymbol

    if obj.getMath() is None:  # type: ignore[attr-defined]
        raise PetabImportError("has no math", field=where)
    expr = sbml_math_to_sympy(obj, ignore_units=True, floats_as_rationals=False, symbol_kwargs={"real": True})
    subs: dict[sp.Basic, sp.Basic] = {}
    for atom in expr.atoms(sp.Dummy):
        if isinstance(atom, TimeSymbol):
            subs[atom] = TIME
        else:
            raise PetabImportError(f"uses the SBML symbol {atom!r}, which igbt does not import", field=where)
    if subs:
        expr = expr.xreplace(subs)
    def ok(f: sp.Basic) -> bool:
        return _supported_function(f) or (allow_piecewise and isinstance(f, sp.Piecewise))

    if any(not ok(f) for f in expr.atoms(sp.Function)):
        bad = sorted(str(type(f).__name__) for f in expr.atoms(sp.Function) if not ok(f))
        raise PetabImportError(f"uses {', '.join(bad)}, which igbt's simulator does not support", field=where)
    return expr  # already sympy (sbmlmath builds it from the MathML tree; no text is parsed)


_FUNCTIONS = (sp.exp, sp.log, sp.tanh, sp.Abs, sp.Min, sp.Max, sp.sinh, sp.cosh, sp.sin, sp.cos)


def _supported_function(f: sp.Basic) -> bool:
    return isinstance(f, _FUNCTIONS)


_INPUT_FORM = "a sum of piecewise(v, (time >= s) && (time < e), 0) terms (a piecewise-constant input)"


def _input_pieces(expr: sp.Expr, where: str) -> tuple[InputPiece, ...]:
    """The pieces of ``Σ_k c_k · piecewise(v_k, (time >= s_k) && (time < e_k), 0)`` (``c_k`` a
    number, s/e/v numbers or symbols), or :class:`PetabImportError`: any other piecewise is refused."""
    pieces = []
    for term in sp.Add.make_args(expr):
        coeff, rest = term.as_coeff_Mul()
        if not isinstance(rest, sp.Piecewise) or len(rest.args) != 2:
            raise PetabImportError(f"uses Piecewise other than {_INPUT_FORM}", field=where)
        (value, cond), (zero, other) = rest.args
        if zero != 0 or other is not sp.true or not _plain(value) or not isinstance(cond, sp.And):
            raise PetabImportError(f"uses Piecewise other than {_INPUT_FORM}", field=where)
        start = end = None
        for rel in cond.args:
            bound = _time_bound(rel)
            if bound is None:
                raise PetabImportError(f"uses Piecewise other than {_INPUT_FORM}", field=where)
            kind, b = bound
            if kind == "start" and start is None:
                start = b
            elif kind == "end" and end is None:
                end = b
            else:
                raise PetabImportError(f"uses Piecewise other than {_INPUT_FORM}", field=where)
        if start is None or end is None:
            raise PetabImportError(f"uses Piecewise other than {_INPUT_FORM}", field=where)
        pieces.append(InputPiece(start, end, value if coeff == 1 else coeff * value))
    return tuple(pieces)


def _plain(e: sp.Basic) -> bool:
    """A number or one symbol (not time): what a piece's start, end and value may be."""
    return bool(e.is_Number) or (isinstance(e, sp.Symbol) and e != TIME)


def _time_bound(rel: sp.Basic) -> tuple[str, sp.Expr] | None:
    """``time >= s`` → ("start", s); ``time < e`` → ("end", e) (either orientation); else None."""
    if isinstance(rel, sp.GreaterThan) and rel.lhs == TIME and _plain(rel.rhs):
        return "start", rel.rhs
    if isinstance(rel, sp.LessThan) and rel.rhs == TIME and _plain(rel.lhs):
        return "start", rel.lhs
    if isinstance(rel, sp.StrictLessThan) and rel.lhs == TIME and _plain(rel.rhs):
        return "end", rel.rhs
    if isinstance(rel, sp.StrictGreaterThan) and rel.rhs == TIME and _plain(rel.lhs):
        return "end", rel.lhs
    return None


def _substitute_rules(rules: dict[sp.Symbol, sp.Expr]) -> dict[sp.Symbol, sp.Expr]:
    """Assignment rules in terms of non-rule symbols (the rules may use each other; no cycles)."""
    done: dict[sp.Symbol, sp.Expr] = {}
    for _ in range(len(rules) + 1):
        changed = False
        for sym, expr in rules.items():
            new = expr.xreplace(done) if done else expr
            if sym in new.free_symbols:
                raise PetabImportError("is an algebraic loop", field=f"assignmentRule[{sym}]")
            if done.get(sym) != new:
                done[sym] = new
                changed = True
        if not changed:
            return done
    raise PetabImportError("assignment rules refer to each other in a cycle", field="listOfRules")


def read_sbml(path: str | Path) -> SbmlModel:  # noqa: C901 - one pass over the SBML elements
    """Translate ``path`` (SBML) or raise :class:`PetabImportError` naming the element at fault."""
    libsbml = _libsbml()
    doc = libsbml.readSBMLFromFile(str(path))
    if doc.getNumErrors(libsbml.LIBSBML_SEV_ERROR) + doc.getNumErrors(libsbml.LIBSBML_SEV_FATAL):
        raise PetabImportError(doc.getErrorLog().toString().strip()[:500], field="sbml")
    props = libsbml.ConversionProperties()
    props.addOption("expandFunctionDefinitions", True)
    if doc.convert(props) != libsbml.LIBSBML_OPERATION_SUCCESS:
        raise PetabImportError("libsbml could not expand the function definitions", field="listOfFunctionDefinitions")
    model = doc.getModel()
    if model is None:
        raise PetabImportError("the document has no model", field="sbml")
    for what, n in (
        ("event", model.getNumEvents()),
        ("constraint", model.getNumConstraints()),
    ):
        if n:
            raise PetabImportError(f"the model has {n} {what}(s); igbt does not import {what}s", field=f"{what}")
    sym = lambda i: sp.Symbol(i, real=True)  # noqa: E731

    rules: dict[sp.Symbol, sp.Expr] = {}
    rate_rules: dict[sp.Symbol, sp.Expr] = {}
    inputs: dict[sp.Symbol, tuple[InputPiece, ...]] = {}
    for rule in model.getListOfRules():
        where = f"rule[{rule.getVariable() or rule.getId()}]"
        if rule.isAlgebraic():
            raise PetabImportError("is an algebraic rule; igbt does not import algebraic rules", field=where)
        target = sym(rule.getVariable())
        expr = _math(rule, where, allow_piecewise=rule.isAssignment())
        if expr.has(sp.Piecewise):
            if model.getParameter(rule.getVariable()) is None:
                raise PetabImportError(f"uses Piecewise; only a parameter may be {_INPUT_FORM}", field=where)
            inputs[target] = _input_pieces(expr, where)
            continue
        (rules if rule.isAssignment() else rate_rules)[target] = expr
    assignments = _substitute_rules(rules)

    initial_assignments = {
        sym(ia.getSymbol()): _math(ia, f"initialAssignment[{ia.getSymbol()}]")
        for ia in model.getListOfInitialAssignments()
    }

    entities: dict[sp.Symbol, sp.Expr] = {}
    states: list[sp.Symbol] = []
    initial: dict[sp.Symbol, sp.Expr] = {}
    volumes: dict[str, sp.Expr] = {}

    for c in model.getListOfCompartments():
        s = sym(c.getId())
        volumes[c.getId()] = s
        if s in rules:
            raise PetabImportError(
                "has an assignment rule; igbt needs constant compartments", field=f"compartment[{s}]"
            )
        if s in rate_rules:
            raise PetabImportError("has a rate rule; igbt needs constant compartments", field=f"compartment[{s}]")
        entities[s] = initial_assignments.get(s, sp.Float(c.getSize() if c.isSetSize() else 1.0))

    for p in model.getListOfParameters():
        s = sym(p.getId())
        value = initial_assignments.get(s, sp.Float(p.getValue()) if p.isSetValue() else None)
        if s in rules or s in inputs:
            continue
        if value is None:
            raise PetabImportError("has no value and no initial assignment", field=f"parameter[{s}]")
        if s in rate_rules:
            states.append(s)
            initial[s] = value
        else:
            entities[s] = value

    species_ids: set[str] = set()
    concentration: dict[sp.Symbol, bool] = {}
    for sp_ in model.getListOfSpecies():
        s = sym(sp_.getId())
        species_ids.add(sp_.getId())
        where = f"species[{s}]"
        if s in rules:
            continue
        conc = not sp_.getHasOnlySubstanceUnits()
        concentration[s] = conc
        vol = volumes[sp_.getCompartment()]
        if s in initial_assignments:
            value = initial_assignments[s]
        elif sp_.isSetInitialConcentration():
            c0 = sp.Float(sp_.getInitialConcentration())
            value = c0 if conc else c0 * vol
        elif sp_.isSetInitialAmount():
            a0 = sp.Float(sp_.getInitialAmount())
            value = a0 / vol if conc else a0
        else:
            raise PetabImportError("has no initial amount, concentration or assignment", field=where)
        if sp_.getConstant() or (sp_.getBoundaryCondition() and s not in rate_rules):
            entities[s] = value  # constant or a boundary species without a rule: its value never changes
            continue
        states.append(s)
        initial[s] = value

    rhs: dict[sp.Symbol, sp.Expr] = {s: sp.Integer(0) for s in states}
    for s, expr in rate_rules.items():
        if s not in rhs:
            raise PetabImportError("is the target of a rate rule but not a parameter or species", field=f"rule[{s}]")
        rhs[s] = expr
    for r in model.getListOfReactions():
        where = f"reaction[{r.getId()}]"
        if r.getFast() if r.isSetFast() else False:
            raise PetabImportError("is a fast reaction; igbt does not import fast reactions", field=where)
        law = r.getKineticLaw()
        if law is None or law.getMath() is None:
            raise PetabImportError("has no kinetic law", field=where)
        if law.getNumLocalParameters() or law.getNumParameters():
            local = {sym(p.getId()): sp.Float(p.getValue()) for p in law.getListOfParameters()}
            local.update({sym(p.getId()): sp.Float(p.getValue()) for p in law.getListOfLocalParameters()})
            rate = _math(law, f"{where}.kineticLaw").xreplace(local)
        else:
            rate = _math(law, f"{where}.kineticLaw")
        for refs, sign in ((r.getListOfReactants(), -1), (r.getListOfProducts(), 1)):
            for ref in refs:
                s = sym(ref.getSpecies())
                if ref.isSetStoichiometryMath() if hasattr(ref, "isSetStoichiometryMath") else False:
                    raise PetabImportError("has stoichiometry math", field=f"{where}.{s}")
                if ref.isSetId() and sym(ref.getId()) in rules | rate_rules | initial_assignments:
                    raise PetabImportError("has a variable stoichiometry", field=f"{where}.{s}")
                if s not in rhs or s in rate_rules:
                    continue  # boundary or constant species, or one governed by a rate rule
                stoich = ref.getStoichiometry() if ref.isSetStoichiometry() else 1.0
                change = sign * sp.Float(stoich) * rate
                if concentration.get(s, False):
                    sp_obj = model.getSpecies(ref.getSpecies())
                    change = change / volumes[sp_obj.getCompartment()]
                rhs[s] = rhs[s] + change
    for m in model.getListOfSpecies():
        if m.getConversionFactor() if m.isSetConversionFactor() else "":
            raise PetabImportError("has a conversion factor", field=f"species[{m.getId()}]")
    if model.isSetConversionFactor():
        raise PetabImportError("the model has a conversion factor", field="model.conversionFactor")
    rhs = {s: e.xreplace(assignments) for s, e in rhs.items()}
    initial = {s: e.xreplace(assignments) for s, e in initial.items()}
    entities = {s: e.xreplace(assignments) for s, e in entities.items()}
    return SbmlModel(
        states=tuple(states),
        rhs=rhs,
        initial=initial,
        entities=entities,
        assignments=assignments,
        species=frozenset(species_ids),
        inputs=inputs,
    )
