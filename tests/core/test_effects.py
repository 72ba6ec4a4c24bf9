"""Effect library: neutral values give back the base model, Haldane contains the plant, errors name the field."""

import json
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from igbt_core.discovery import (
    EFFECTS,
    apply_effect,
    apply_request,
    custom_effect,
    custom_term,
    roles,
)
from igbt_core.estimation.noise import NoiseModel
from igbt_core.models import ModelSpec, Parameter, SpecError, State, fedbatch, fedbatch_haldane
from igbt_core.simulate import Experiment, SimOptions, simulate
from igbt_core.simulate.initial_states import extend_experiments
from igbt_core.study.casestudy import case_study, experiments

EXPECTED_TARGETS = {
    "haldane": ["r_X"],  # r_P already has substrate inhibition
    "contois": ["r_X"],
    "product_inhibition": ["r_P"],  # r_X is already inhibited by c_P
    "product_inhibition_exp": ["r_X", "r_P"],
    "crowding": ["r_X"],
    "lag": ["r_X"],
    "maintenance": ["m_S"],
    "death": ["m_X"],
    "growth_associated_product": ["m_P"],
    "sequential_uptake": [],  # the case study carries no unconsumed compound (V is its volume)
    "inhibition_by": [],
}


def _theta(spec, base_values):
    return np.array([base_values.get(p.name, p.nominal) for p in spec.parameters], dtype=float)


def test_registry_documents_at_least_eight_effects_with_their_targets():
    spec = fedbatch()
    assert len(EFFECTS) >= 8
    for name, effect in EFFECTS.items():
        assert effect.name == name and effect.description and effect.equation
        assert effect.targets(spec) == EXPECTED_TARGETS[name], name
        assert json.dumps(effect.to_json(spec))
    assert roles(spec) == {"biomass": ["m_X"], "substrates": ["m_S"], "products": ["m_P"], "growth_rates": ["r_X"]}


def test_neutral_values_reproduce_the_base_trajectories():
    base = fedbatch()
    values = dict(zip(base.parameter_names, case_study().plant_params, strict=True))
    exps = experiments()
    y0 = simulate(base, _theta(base, values), exps).y
    noise = NoiseModel.case_study()
    sigma = np.stack([noise.sigma(o, y0[..., j]) for j, o in enumerate(base.output_names)], axis=-1)
    for name, effect in EFFECTS.items():
        for target in effect.targets(base):
            spec = effect.apply(base, target)
            assert spec.effects == (f"{name}({target})",)
            new = [p for p in spec.parameters if p.name not in base.parameter_names]
            for p in new:
                assert p.upper / p.lower >= 1e3, p  # log10-wide priors
            if not effect.nested:
                assert name == "contois" and all(p.nominal is None for p in new)
                continue
            for p in new:
                assert p.nominal in (p.lower, p.upper), p  # switched off at a bound
            res = simulate(spec, _theta(spec, values), extend_experiments(spec, exps))
            assert res.feasible.all()
            dev = np.nanmax(np.abs(res.y - y0) / sigma)
            assert dev < 0.01, (name, target, dev)  # < 1 % of the measurement noise


def test_haldane_on_growth_contains_the_plant_exactly():
    spec = EFFECTS["haldane"].apply(fedbatch(), "r_X")
    plant = fedbatch_haldane()
    assert spec.parameter_names[-1] == "K_ISX"
    a, b = spec.to_symbolic(), plant.to_symbolic()
    k1, k2 = sp.Symbol("K_ISX", real=True), sp.Symbol("K_IS", real=True)
    for fa, fb in zip(a.rhs, b.rhs, strict=True):
        assert sp.simplify(fa.subs(k1, 10) - fb.subs(k2, 10)) == 0
    theta = case_study().plant_params
    ya = simulate(spec, np.r_[theta, 10.0], experiments()).y
    yb = simulate(plant, theta, experiments()).y
    np.testing.assert_allclose(ya, yb, rtol=1e-12, atol=1e-14)


def test_haldane_of_production_and_effects_on_another_model():
    """Any spec with the structure: a concentration-based chemostat with its own names."""
    chemo = ModelSpec(
        name="chemostat",
        states=(State("Glc", "g/L"), State("X", "g/L"), State("Lac", "g/L")),
        parameters=(
            Parameter("mu_max", 1e-3, 2.0, "1/h"),
            Parameter("K_s", 1e-3, 1e2, "g/L"),
            Parameter("Y", 1e-2, 10.0),
            Parameter("q_max", 1e-4, 1.0, "1/h"),
            Parameter("K_q", 1e-3, 1e2, "g/L"),
        ),
        inputs=("D",),
        constants={"Glc_in": 50.0},
        rates={"mu": "mu_max*Glc/(K_s + Glc)", "q": "q_max*Glc/(K_q + Glc)"},
        derivatives={"Glc": "D*(Glc_in - Glc) - Y*mu*X - q*X", "X": "(mu - D)*X", "Lac": "q*X - D*Lac"},
        outputs={"c_Glc": "Glc", "c_X": "X", "c_Lac": "Lac"},
    ).validate()
    assert EFFECTS["haldane"].targets(chemo) == ["mu", "q"]  # growth and production
    q = EFFECTS["haldane"].apply(chemo, "q")
    glc, kq, ki = sp.symbols("Glc K_q K_ISq", real=True)
    assert sp.simplify(q.rate_expressions()["q"] - sp.Symbol("q_max", real=True) * glc / (kq + glc + glc**2 / ki)) == 0
    assert EFFECTS["death"].targets(chemo) == ["X"]
    assert EFFECTS["maintenance"].targets(chemo) == ["Glc"]
    assert EFFECTS["product_inhibition"].targets(chemo) == ["mu", "q"]
    assert "Lac" in EFFECTS["product_inhibition"].apply(chemo, "mu").rates["mu"]
    both = EFFECTS["contois"].apply(EFFECTS["maintenance"].apply(chemo, "Glc"), "mu")
    assert both.effects == ("maintenance(Glc)", "contois(mu)")
    assert "K_s" not in both.parameter_names and "K_q" in both.parameter_names  # replaced; q keeps its own
    mu, x, kc = sp.symbols("mu_max X K_Cmu", real=True)
    assert sp.simplify(both.rate_expressions()["mu"] - mu * glc / (kc * x + glc)) == 0
    again = ModelSpec.from_json(json.dumps(both.to_json()))
    assert again.content_hash() == both.content_hash()


def test_fedbatch_effects_compose_and_roundtrip():
    spec = EFFECTS["maintenance"].apply(EFFECTS["haldane"].apply(fedbatch(), "r_X"), "m_S", {"epsilon": 0.1})
    assert spec.effects == ("haldane(r_X)", "maintenance(m_S; epsilon=0.1)")
    assert spec.constants["eps_mS"] == 0.1
    assert "c_S/(c_S + eps_mS)" in spec.derivatives["m_S"]  # the substrate-availability guard
    assert ModelSpec.from_json(spec.to_json()).to_json() == spec.to_json()


@pytest.mark.parametrize(
    ("effect", "target", "options", "field"),
    [
        ("haldane", "r_P", None, "rates.r_P"),  # already has substrate inhibition
        ("haldane", "c_S", None, "rates.c_S"),  # not a kinetic rate
        ("haldane", "m_S", None, "target"),  # a state, not a rate
        ("haldane", "r_X", {"substrate": "c_P"}, "options.substrate"),
        ("haldane", "r_X", {"K_I": 3}, "options.K_I"),
        ("haldane", "r_X", {"name": "K_SX"}, "options.name"),
        ("haldane", "r_X", {"lower": 10.0, "upper": 1.0}, "options.upper"),
        ("haldane", "r_X", {"nominal": 1e9}, "options.nominal"),
        ("product_inhibition", "r_X", None, "rates.r_X"),  # already inhibited by c_P
        ("product_inhibition", "r_P", {"product": "Z"}, "options.product"),
        ("lag", "r_P", None, "rates.r_P"),  # not a growth rate
        ("death", "m_S", None, "derivatives.m_S"),
        ("death", "r_X", None, "target"),
        ("maintenance", "m_X", None, "derivatives.m_X"),
        ("maintenance", "m_P", None, "derivatives.m_P"),
        ("maintenance", "V", None, "derivatives.V"),
        ("maintenance", "m_S", {"biomass": "m_Q"}, "options.biomass"),
        ("growth_associated_product", "m_S", None, "derivatives.m_S"),
        ("nonsense", "r_X", None, "effect"),
    ],
)
def test_bad_targets_and_options_raise_naming_the_field(effect, target, options, field):
    with pytest.raises(SpecError) as err:
        apply_effect(fedbatch(), effect, target, options)
    assert err.value.field == field
    assert str(err.value).startswith(field)


def test_added_states_get_initial_values_from_the_spec_or_the_experiment():
    spec = EFFECTS["lag"].apply(fedbatch(), "r_X")
    assert spec.state_names[-1] == "a_X" and spec.constants["a_X_0"] == 0.0
    exps = extend_experiments(spec, experiments())
    assert all(e.initial_state["a_X"] == 0.0 for e in exps)
    assert exps[0].initial_state["c_S"] == 27.0  # the rest untouched
    pre = Experiment("pre", {"c_S": 5.0, "c_X": 1.0, "c_P": 0.0, "V": 1.0}, 10.0, (5.0, 10.0), constants={"a_X_0": 1.0})
    assert extend_experiments(spec, [pre])[0].initial_state["a_X"] == 1.0  # a pre-adapted inoculum
    half = EFFECTS["lag"].apply(fedbatch(), "r_X", {"initial": 0.5})
    assert half.constants["a_X_0"] == 0.5
    bare = ModelSpec.from_json({**spec.to_json(), "constants": {"c_S_in": 200.0}})
    with pytest.raises(SpecError) as err:
        extend_experiments(bare, experiments())
    assert err.value.field == "initial_state.a_X"


def test_custom_terms_add_to_derivatives_and_multiply_rates():
    base = fedbatch()
    spec = custom_term(base, "m_X", "- k_x*m_X", {"k_x": {"lower": 1e-6, "upper": 1.0, "nominal": 1e-6, "unit": "1/h"}})
    assert spec.derivatives["m_X"] == "r_X*m_X + (- k_x*m_X)"
    assert spec.effects == ("custom(derivatives.m_X: add - k_x*m_X)",)
    rate = custom_term(base, "rates.r_X", "K_o/(K_o + c_P**2)", {"K_o": {"lower": 1e-2, "upper": 1e4}})
    assert rate.rates["r_X"].endswith("*(K_o/(K_o + c_P**2))")
    values = dict(zip(base.parameter_names, case_study().plant_params, strict=True))
    y0 = simulate(base, _theta(base, values), experiments()).y
    y1 = simulate(spec, _theta(spec, values), experiments()).y
    assert np.nanmax(np.abs(y1 - y0)) < 1e-3
    effect = custom_effect("m_X", "- k_x*m_X", {"k_x": {"lower": 1e-6, "upper": 1.0, "nominal": 1e-6}})
    assert effect.targets(base) == ["m_X"] and effect.is_nested(base, effect.apply(base, "m_X"))
    loud = custom_effect("m_X", "- k_x*m_X", {"k_x": {"lower": 1e-2, "upper": 1.0, "nominal": 0.5}})
    assert not loud.is_nested(base, loud.apply(base, "m_X"))
    body = {"custom": {"target": "m_S", "expression": "-k_y*m_X", "parameters": {"k_y": {"lower": 1e-6, "upper": 1}}}}
    assert apply_request(base, body).parameter_names[-1] == "k_y"
    assert apply_request(base, {"effect": "death", "target": "m_X"}).effects == ("death(m_X)",)


@pytest.mark.parametrize(
    ("expression", "params", "field"),
    [
        ("__import__('os').system('ls')", {}, "custom.expression"),
        ("m_X.__class__", {}, "custom.expression"),
        ("(lambda: 1)()", {}, "custom.expression"),
        ("open('/etc/passwd')", {}, "custom.expression"),
        ("[m_X]*10", {}, "custom.expression"),
        ("k_x if m_X else 0", {"k_x": {"lower": 1e-3, "upper": 1.0}}, "custom.expression"),
        ("2**10**10", {}, "custom.expression"),
        ("exp(m_X, 2)", {}, "custom.expression"),
        ("k_x*foo", {"k_x": {"lower": 1e-3, "upper": 1.0}}, "custom.expression"),
        (
            "-k_x*m_X",
            {"k_x": {"lower": 1e-3, "upper": 1.0}, "k_y": {"lower": 1e-3, "upper": 1.0}},
            "custom.parameters.k_y",
        ),
        ("-K_SX*m_X", {"K_SX": {"lower": 1e-3, "upper": 1.0}}, "custom.parameters.K_SX"),
        ("-k_x*m_X", {"k_x": {"lower": 1.0, "upper": 1e-3}}, "custom.parameters.k_x.upper"),
        ("-k_x*m_X", {"k_x": {"upper": 1.0}}, "custom.parameters.k_x.lower"),
        ("-k_x*m_X", {"k_x": {"lower": 1e-3, "upper": 1.0, "code": "x"}}, "custom.parameters.k_x.code"),
        ("x" * 3000, {}, "custom.expression"),
    ],
)
def test_hostile_or_broken_custom_terms_are_rejected(expression, params, field):
    with pytest.raises(SpecError) as err:
        custom_term(fedbatch(), "m_X", expression, params)
    assert err.value.field == field, err.value
    assert str(err.value).startswith(field)


def test_custom_term_targets_and_modes_are_checked():
    for target, mode, field in (
        ("Q", None, "custom.target"),
        ("m_X", "replace", "custom.mode"),
        (3, None, "custom.target"),
    ):
        with pytest.raises(SpecError) as err:
            custom_term(fedbatch(), target, "-m_X", {}, mode=mode)
        assert err.value.field == field
    with pytest.raises(SpecError) as err:
        apply_request(fedbatch(), {"custom": {"target": "m_X"}})
    assert err.value.field == "custom.expression"
    with pytest.raises(SpecError) as err:
        apply_request(fedbatch(), {"effect": "death", "target": "m_X", "extra": 1})
    assert err.value.field == "extra"
    assert math.isfinite(len(EFFECTS))


def test_a_rate_that_is_not_real_at_the_generic_points_gives_no_role_instead_of_an_error():
    """``sqrt(S − 3)`` is complex where S < 3: the structure analysis treats its sign as unknown
    (no role, no target) instead of raising TypeError (found by a new user's model)."""
    spec = ModelSpec(
        name="sqrt_growth", states=(State("S"), State("X")),
        parameters=(Parameter("k", 0.01, 10.0), Parameter("Y", 0.1, 10.0)),
        derivatives={"S": "-k*sqrt(S - 3)*X/Y", "X": "k*sqrt(S - 3)*X"}, outputs={"c_S": "S", "c_X": "X"},
    ).validate()
    assert set(roles(spec)) == {"biomass", "substrates", "products", "growth_rates"}
    for effect in EFFECTS.values():
        assert isinstance(effect.targets(spec), list)


def test_a_new_parameter_s_unit_names_the_model_s_own_states():
    """A yield or maintenance coefficient is per gram of the model's own product or substrate (the
    yeast/ethanol model's ethanol m_E and glucose m_G), not the case study's P and S."""
    from igbt_core.benchmarks.design import yeast

    spec = yeast()
    alpha = apply_effect(spec, "growth_associated_product", "m_E").parameters[-1]
    m_s = apply_effect(spec, "maintenance", "m_G").parameters[-1]
    assert (alpha.name, alpha.unit) == ("alpha_E", "g_E/g_X")
    assert (m_s.name, m_s.unit) == ("m_sG", "g_G/(g_X h)")
    assert apply_effect(fedbatch(), "growth_associated_product", "m_P").parameters[-1].unit == "g_P/g_X"


# --- effects real data ask for (issue 17): a second substrate, inhibition by a carried compound ---

def _diauxie_model() -> ModelSpec:
    """Monod growth on glucose; xylose and furfural carried along unconsumed (the HPLC example's shape)."""
    return ModelSpec.from_json({
        "name": "diauxie",
        "states": ["X", "Glc", "Xyl", "E", "Fur"],
        "parameters": [{"name": "mu_max", "lower": 0.01, "upper": 2.0}, {"name": "K_S", "lower": 0.01, "upper": 100.0},
                       {"name": "Y_XS", "lower": 0.01, "upper": 10.0}, {"name": "Y_EX", "lower": 0.01, "upper": 100.0}],
        "rates": {"mu": "mu_max*Glc/(K_S + Glc)"},
        "derivatives": {"X": "mu*X", "Glc": "-mu*X/Y_XS", "Xyl": "0", "E": "Y_EX*mu*X", "Fur": "0"},
        "outputs": {"glucose": "Glc", "xylose": "Xyl", "ethanol": "E", "furfural": "Fur"},
    }).validate()


_DIAUXIE_THETA = {"mu_max": 0.3, "K_S": 1.0, "Y_XS": 0.1, "Y_EX": 4.5}
_DIAUXIE_X0 = {"X": 0.5, "Glc": 40.0, "Xyl": 20.0, "E": 0.0, "Fur": 0.5}


def test_the_new_effects_find_the_unconsumed_compounds_as_targets():
    spec = _diauxie_model()
    assert EFFECTS["sequential_uptake"].targets(spec) == ["Xyl", "Fur"]  # not X, Glc (consumed), E (a product)
    assert EFFECTS["inhibition_by"].targets(spec) == ["Xyl", "Fur"]
    after = EFFECTS["sequential_uptake"].apply(spec, "Xyl")
    assert EFFECTS["sequential_uptake"].targets(after) == ["Fur"]  # xylose is consumed now
    assert EFFECTS["inhibition_by"].targets(after) == ["Xyl", "Fur"]  # a consumed compound may inhibit too
    assert EFFECTS["inhibition_by"].targets(EFFECTS["inhibition_by"].apply(after, "Fur")) == ["Xyl"]


def test_sequential_uptake_adds_glucose_repressed_xylose_consumption():
    spec = EFFECTS["sequential_uptake"].apply(_diauxie_model(), "Xyl")
    assert spec.effects == ("sequential_uptake(Xyl)",)
    q, kz, kr = spec.parameters[-3:]
    assert (q.name, kz.name, kr.name) == ("q_Xyl", "K_Xyl", "K_RXyl")
    assert q.nominal == q.lower and q.upper / q.lower >= 1e3 and kz.upper / kz.lower >= 1e3
    sym = dict(zip(spec.state_names, spec.to_symbolic().rhs, strict=True))
    X, G, Z, qs, K, KR = sp.symbols("X Glc Xyl q_Xyl K_Xyl K_RXyl", real=True)
    assert sp.simplify(sym["Xyl"] + qs * X * Z / (K + Z) * KR / (KR + G)) == 0
    assert roles(spec)["substrates"] == ["Glc", "Xyl"]
    with pytest.raises(SpecError) as err:
        apply_effect(spec, "sequential_uptake", "Xyl")
    assert err.value.field == "derivatives.Xyl"  # already consumed
    with pytest.raises(SpecError) as err:
        apply_effect(_diauxie_model(), "sequential_uptake", "Xyl", {"substrate": "Fur"})
    assert err.value.field == "options.substrate"


def test_sequential_uptake_after_glucose_matches_the_analytic_solution():
    """No glucose: X is constant and Z' = −q·X·Z/(K + Z)·K_R/K_R, so K·ln(Z/Z0) + Z − Z0 = −q·X·t."""
    spec = EFFECTS["sequential_uptake"].apply(_diauxie_model(), "Xyl")
    theta = np.array([*_DIAUXIE_THETA.values(), 0.2, 5.0, 1.0])
    t = np.linspace(1.0, 12.0, 12)
    x0 = {**_DIAUXIE_X0, "Glc": 0.0}
    res = simulate(spec, theta, [Experiment("e", x0, 12.0, tuple(t))], options=SimOptions(rtol=1e-10, atol=1e-12))
    z = res.y[0, 0, :, spec.output_names.index("xylose")]
    lhs = 5.0 * np.log(z / 20.0) + z - 20.0
    np.testing.assert_allclose(lhs, -0.2 * 0.5 * t, rtol=1e-7)


def test_both_new_effects_match_a_scipy_reference_and_are_nested():
    base = _diauxie_model()
    spec = EFFECTS["inhibition_by"].apply(EFFECTS["sequential_uptake"].apply(base, "Xyl"), "Fur")
    assert spec.effects == ("sequential_uptake(Xyl)", "inhibition_by(Fur)")
    assert spec.parameters[-1].name == "K_IFur" and spec.parameters[-1].nominal == spec.parameters[-1].upper
    mu_max, K_S, Y_XS, Y_EX = _DIAUXIE_THETA.values()
    q, K, KR, KI = 0.15, 3.0, 0.5, 0.8

    def rhs(_t, y):
        X, G, Z, _E, F = y
        mu = mu_max * G / (K_S + G) * KI / (KI + F)
        up = q * X * Z / (K + Z) * KR / (KR + G)
        return [mu * X, -mu * X / Y_XS, -up, Y_EX * mu * X, 0.0]

    t = np.linspace(2.0, 40.0, 20)
    ref = solve_ivp(rhs, (0.0, 40.0), list(_DIAUXIE_X0.values()), t_eval=t, method="Radau", rtol=1e-11, atol=1e-12)
    exp = Experiment("e", _DIAUXIE_X0, 40.0, tuple(t))
    res = simulate(spec, np.array([mu_max, K_S, Y_XS, Y_EX, q, K, KR, KI]), [exp],
                   options=SimOptions(rtol=1e-10, atol=1e-12))
    order = [spec.state_names.index(s) for s in ("X", "Glc", "Xyl", "E", "Fur")]
    np.testing.assert_allclose(res.x[0, 0][:, order], ref.y.T, rtol=1e-6, atol=1e-8)
    # nested: at the neutral values (q at its lower bound, K_I at its upper) the base trajectories come back
    y0 = simulate(base, np.array(list(_DIAUXIE_THETA.values())), [exp]).y[0, 0]
    neutral = [p.nominal if p.nominal is not None else math.sqrt(p.lower * p.upper) for p in spec.parameters[4:]]
    y1 = simulate(spec, np.array([*_DIAUXIE_THETA.values(), *neutral]), [exp]).y[0, 0]
    sigma = 0.03 * np.abs(y0) + 0.01
    assert np.max(np.abs(y1 - y0) / sigma) < 0.01
    assert EFFECTS["sequential_uptake"].is_nested(base, spec) and EFFECTS["inhibition_by"].nested


@pytest.mark.parametrize(
    ("effect", "target", "options", "field"),
    [
        ("sequential_uptake", "Glc", None, "derivatives.Glc"),  # already the growth substrate
        ("sequential_uptake", "E", None, "derivatives.E"),  # a product
        ("sequential_uptake", "X", None, "derivatives.X"),
        ("sequential_uptake", "mu", None, "target"),
        ("inhibition_by", "Fur", {"rate": "nope"}, "options.rate"),
        ("inhibition_by", "Glc", None, "derivatives.Glc"),  # the growth substrate (haldane's case)
        ("inhibition_by", "E", None, "derivatives.E"),  # a product (product_inhibition's case)
        ("inhibition_by", "X", None, "derivatives.X"),
        ("inhibition_by", "Fur", {"rate": 3}, "options.rate"),
    ],
)
def test_bad_targets_of_the_new_effects_name_the_field(effect, target, options, field):
    with pytest.raises(SpecError) as err:
        apply_effect(_diauxie_model(), effect, target, options)
    assert err.value.field == field
