"""Per-group parameters (replicates and strains): the expanded model, the experiments' group
indicators, M_id, the joint fit, the FIM intervals and the between-replicate scatter."""

import re
from dataclasses import replace

import numpy as np
import pytest

from igbt_core.errors import ConfigError, ExperimentError
from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.estimate import ParameterEstimate
from igbt_core.estimation.groups import PerGroup
from igbt_core.estimation.online import reidentify
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.estimation.replicates import replicate_scatter
from igbt_core.estimation.summary import uncertainty
from igbt_core.models.builtin import fedbatch
from igbt_core.simulate.batch import compile_model, simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.study import casestudy as cs
from igbt_core.study.dataset import experiment_from_body

TRUE = {"Y_SX": 0.5, "K_SX": 1.0, "K_PX": 50.0, "Y_SP": 1.0, "mu_maxP": 0.02, "k_m": 1.0, "k_i": 50.0}
MU = {"s1": 0.1, "s2": 0.15, "s3": 0.2, "s4": 0.25}


def _grouped_experiments(groups):
    """AV1 and AV2 of the case study once per group (ids AV1_s1 …)."""
    fit = [e for e in cs.experiments() if e.role == "fit"]
    return [replace(e, id=f"{e.id}_{g}", group=g) for g in groups for e in fit]


def _theta(spec):
    return np.array([MU[n.split("__")[1]] if n.startswith("mu_maxX__") else TRUE[n] for n in spec.parameter_names])


def _synthetic(cfg, exps, rng, rel=0.02, abs_=0.01):
    """Measurements of the expanded model at the known θ with the case study's kind of noise."""
    assigned = cfg.assign_groups(exps)
    res = simulate(compile_model(cfg.model), _theta(cfg.model)[None, :], assigned)
    out = []
    for k, e in enumerate(assigned):
        for i, t in enumerate(e.t_out):
            for j, o in enumerate(cfg.model.output_names):
                y = float(res.y[0, k, i, j])
                noisy = y * (1 + rel * rng.standard_normal()) + abs_ * rng.standard_normal()
                out.append(Measurement(e.id, t, o, noisy))
    return out


# ------------------------------------------------------------------------------ the expansion
def test_expansion_names_bounds_constants_and_expressions():
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2"]}})
    spec = cfg.model
    assert spec.parameter_names == ("Y_SX", "mu_maxX__s1", "mu_maxX__s2", "K_SX", "K_PX", "Y_SP", "mu_maxP",
                                    "k_m", "k_i")
    base = {p.name: p for p in fedbatch().parameters}["mu_maxX"]
    for g in ("s1", "s2"):
        p = {p.name: p for p in spec.parameters}[f"mu_maxX__{g}"]
        assert (p.lower, p.upper, p.unit, p.scale) == (base.lower, base.upper, base.unit, base.scale)
    assert spec.constants["in_group__s1"] == spec.constants["in_group__s2"] == 0.0
    assert not re.search(r"\bmu_maxX\b", spec.rates["r_X"]) and "in_group__s2*mu_maxX__s2" in spec.rates["r_X"]
    # the JSON round trip keeps the setting and does not expand twice
    again = StudyConfig.from_json(cfg.to_json())
    assert again.model.parameter_names == spec.parameter_names
    assert again.to_json()["per_group"] == {"mu_maxX": ["s1", "s2"]}
    assert PerGroup.from_json({"mu_maxX": ["s1", "s2"]}).expand(spec) is spec
    # without per_group nothing changes
    assert StudyConfig.from_json({"model": "fedbatch"}).model.parameter_names == fedbatch().parameter_names


def test_only_whole_names_are_replaced():
    """k per group leaves k2, x_k and the number 1e-3 alone."""
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.models.spec import ModelSpec

    spec = ModelSpec.from_json({
        "name": "decay", "states": ["x"], "constants": {"x_k": 2.0},
        "parameters": [{"name": "k", "lower": 0.01, "upper": 1.0}, {"name": "k2", "lower": 0.01, "upper": 1.0}],
        "derivatives": {"x": "-k*x*1e-3 - k2*x*x_k"}, "outputs": {"y": "x"}})
    cfg = StudyConfig(model=spec, noise=NoiseModel(a={"y": 0.0}, b={"y": 0.1}),
                      per_group=PerGroup((("k", ("a", "b")),)))
    assert cfg.model.derivatives["x"] == "-(in_group__a*k__a + in_group__b*k__b)*x*1e-3 - k2*x*x_k"


@pytest.mark.parametrize(("per_group", "field"), [
    ({"mu_max": ["s1"]}, "per_group.mu_max"),  # not a parameter of fedbatch
    ({"mu_maxX": []}, "per_group.mu_maxX"),
    ({"mu_maxX": ["s1", "s1"]}, "per_group.mu_maxX"),
    ({"mu_maxX": ["1st"]}, "per_group.mu_maxX[0]"),
    ({"mu_maxX": ["s" * 21]}, "per_group.mu_maxX[0]"),
    ({"mu_maxX": "s1"}, "per_group.mu_maxX"),
    (["mu_maxX"], "per_group"),
    ({"mu_maxX": [f"g{i}" for i in range(60)]}, "per_group.mu_maxX"),  # too many groups
])
def test_bad_group_config_names_the_field(per_group, field):
    with pytest.raises(ConfigError) as err:
        StudyConfig.from_json({"model": "fedbatch", "per_group": per_group})
    assert err.value.field == field


def test_too_many_expanded_parameters_is_refused_naming_per_group():
    groups = [f"g{i}" for i in range(20)]
    with pytest.raises(ConfigError) as err:
        StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": groups, "K_SX": groups, "Y_SX": groups}})
    assert err.value.field == "per_group"


def test_experiments_without_or_outside_the_groups_are_refused_naming_the_field():
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2"]}})
    exp = cs.experiments()[0]
    with pytest.raises(ConfigError) as err:
        cfg.assign_groups([exp])
    assert err.value.field == "experiments.AV1.group"
    with pytest.raises(ConfigError) as err:
        cfg.assign_groups([replace(exp, group="s3")])
    assert err.value.field == "experiments.AV1.group" and "'s3'" in err.value.message
    with pytest.raises(ConfigError) as err:
        cfg.assign_groups([replace(exp, group="s1", constants={"in_group__s2": 1.0})])
    assert err.value.field == "experiments.AV1.constants.in_group__s2"
    with pytest.raises(ConfigError) as err:
        reidentify(cfg, [exp], [Measurement("AV1", 1.0, "c_X", 1.0)], None)
    assert err.value.field == "experiments.AV1.group"
    placed = cfg.assign_groups([replace(exp, group="s2")])[0]
    assert placed.constants["in_group__s1"] == 0.0 and placed.constants["in_group__s2"] == 1.0
    assert placed.constants["c_S_in"] == exp.constants["c_S_in"]


def test_a_group_label_is_a_name():
    with pytest.raises(ExperimentError) as err:
        Experiment("e", {"c_S": 1.0}, 1.0, group="no spaces")
    assert err.value.field == "group"
    body = {"id": "e", "initial_state": {"c_S": 1.0}, "t_end": 1.0, "group": 7}
    with pytest.raises(ExperimentError) as err:
        experiment_from_body(body)
    assert err.value.field == "experiments[0].group"
    good = experiment_from_body(body | {"group": "strain_A"})
    assert good.group == "strain_A" and good.to_json()["group"] == "strain_A"
    assert "group" not in Experiment("e", {"c_S": 1.0}, 1.0).to_json()


# ---------------------------------------------------------------------------- identifiability
def test_m_id_treats_the_indicators_as_known_constants():
    """Each μ_max__g has the base model's μ_max column (the rank test of one group's model), the
    shared parameters theirs; a group without fit data identifies nothing."""
    base = StudyConfig.from_json({"model": "fedbatch"})
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2", "s3"]}})
    m_base, _ = base.computed_m_id()
    m, text = cfg.computed_m_id()
    cols = {n: j for j, n in enumerate(fedbatch().parameter_names)}
    for j, name in enumerate(cfg.model.parameter_names):
        source = "mu_maxX" if name.startswith("mu_maxX__") else name
        assert np.array_equal(m[:, j], m_base[:, cols[source]]), name
    assert "group indicators known constants" in text


def test_tightening_per_group_uses_each_groups_own_elites():
    """μ_max__g is tightened around the elites of group g's data, a shared parameter around the
    elites of every group, a group without data keeps its prior bounds."""
    from igbt_core.estimation.sampling import latin_hypercube_log10
    from igbt_core.estimation.screening import Ranking

    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2", "s3"]}})
    spec, names = cfg.model, cfg.model.parameter_names
    lo, hi = np.array(spec.lower_bounds), np.array(spec.upper_bounds)
    samples = latin_hypercube_log10(60, lo, hi, np.random.default_rng(0))
    fit = _grouped_experiments(["s1", "s2"])  # s3 has no experiment
    phi = np.full((60, len(fit), 3), 100.0)
    best = {"s1": [3, 7, 11], "s2": [20, 21, 40]}
    for k, e in enumerate(fit):
        phi[best[e.group], k, :] = 1.0
    ranking = Ranking(phi=phi.sum(axis=(1, 2)), phi_out=phi.sum(axis=1), feasible=np.ones(60, bool),
                      interpolated=False, phi_exp_out=phi)
    box = cfg.per_group.tighten(samples, ranking, np.ones((3, len(names)), np.int8), spec, fit, n_best=3)

    def hull(rows, j):
        return samples[rows, j].min(), samples[rows, j].max()

    for g in ("s1", "s2"):
        j = names.index(f"mu_maxX__{g}")
        want = hull(best[g], j)
        assert box.lower[j] <= want[0] and box.upper[j] >= want[1]
        assert np.log10(box.upper[j] / box.lower[j]) <= max(np.log10(want[1] / want[0]), 0.05) + 1e-9
    j3 = names.index("mu_maxX__s3")
    assert (box.lower[j3], box.upper[j3]) == (lo[j3], hi[j3]) and not box.tightened[j3]
    k = names.index("K_SX")
    assert (box.lower[k], box.upper[k]) == pytest.approx(hull(best["s1"] + best["s2"], k))
    assert box.contributors[k] == ("c_S", "c_X", "c_P")


# ------------------------------------------------------------------------------ the joint fit
def test_joint_objective_is_the_sum_of_the_groups_base_model_objectives():
    """Φ and its Jacobian of the expanded model on all experiments equal those of the base model
    fitted to each group's experiments with μ_max = μ_max__g (an independent path: no expansion)."""
    groups = ["s1", "s2", "s3"]
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": groups}})
    exps = _grouped_experiments(groups)
    meas = _synthetic(cfg, exps, np.random.default_rng(3))
    joint = Problem(cfg.model, cfg.assign_groups(exps), meas, cfg.noise)
    x = np.log10(_theta(cfg.model)) + np.random.default_rng(4).normal(0, 0.05, joint.n_parameters)
    r, J = joint.residuals_and_jacobian(x)
    base = fedbatch()
    phi, grad = 0.0, np.zeros(joint.n_parameters)
    names = cfg.model.parameter_names
    for g in groups:
        mine = [e for e in exps if e.group == g]
        prob = Problem(base, mine, [m for m in meas if m.experiment_id in {e.id for e in mine}], cfg.noise)
        xb = np.array([x[names.index(f"mu_maxX__{g}" if n == "mu_maxX" else n)] for n in base.parameter_names])
        phi_g, grad_g = prob.gradient(xb)
        phi += phi_g
        for k, n in enumerate(base.parameter_names):
            grad[names.index(f"mu_maxX__{g}" if n == "mu_maxX" else n)] += grad_g[k]
    assert r @ r == pytest.approx(phi, rel=1e-10)
    assert 2 * J.T @ r == pytest.approx(grad, rel=1e-7, abs=1e-8)


def test_joint_fit_recovers_each_groups_mu_max_within_its_interval():
    groups = ["s1", "s2", "s3", "s4"]
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": groups}, "n_sim": 100, "n_ref": 3})
    exps = _grouped_experiments(groups)
    est, _ = reidentify(cfg, exps, _synthetic(cfg, exps, np.random.default_rng(1)), None)
    assert est.status == "ok"
    for g, mu in MU.items():
        p = est.parameters[f"mu_maxX__{g}"]
        assert p.ci95[0] <= mu <= p.ci95[1], (g, p.value, p.ci95)
        assert abs(p.value / mu - 1) < 0.05
        assert p.identifiable_from  # tightened by its group's data
    assert "mu_maxX" not in est.parameters
    assert est.m_id is not None and est.m_id.parameters == cfg.model.parameter_names


def test_fim_intervals_match_the_finite_difference_hessian():
    """At the optimum the FIM JᵀJ equals half the Hessian of Φ (Gauss–Newton, small residuals):
    the covariance the intervals come from agrees with 2·H⁻¹ from central differences."""
    groups = ["s1", "s2"]
    model = fedbatch()
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": groups}})
    exps = _grouped_experiments(groups)
    meas = _synthetic(cfg, exps, np.random.default_rng(7), rel=0.002, abs_=0.001)
    prob = Problem(cfg.model, cfg.assign_groups(exps), meas, cfg.noise)
    lo, hi = prob.log10_bounds()
    run = local_refine(prob, np.log10(_theta(cfg.model)), lo, hi, Tracker(), max_nfev=200)
    cov, _ = uncertainty(prob, run.x)
    assert model.parameter_names  # the base model is untouched
    n, h = run.x.size, 1e-3
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            def f(di, dj, i=i, j=j):
                x = run.x.copy()
                x[i] += di
                x[j] += dj
                return prob.objective(x)
            H[i, j] = H[j, i] = (f(h, h) - f(h, -h) - f(-h, h) + f(-h, -h)) / (4 * h * h)
    cov_fd = 2 * np.linalg.inv(H)
    sd, sd_fd = np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov_fd))
    for name in ("mu_maxX__s1", "mu_maxX__s2", "Y_SX", "K_SX"):
        k = cfg.model.parameter_names.index(name)
        assert sd[k] == pytest.approx(sd_fd[k], rel=0.1), name


# ---------------------------------------------------------------------- between-replicate scatter
def _pe(name, value, sd):
    z = 1.959963984540054
    ci = (value * 10 ** (-z * sd), value * 10 ** (z * sd))
    return ParameterEstimate(name, value, ci, False, True, sd, (1e-3, 1.0), None, ())


def test_replicate_scatter_against_the_joint_interval():
    per_group = PerGroup((("mu", ("a", "b")),))
    groups = {"a1": "a", "a2": "a", "a3": "a", "b1": "b", "b2": "b"}
    values = {"a1": 0.10, "a2": 0.11, "a3": 0.12, "b1": 0.2, "b2": 0.3}
    separate = {e: {"mu": _pe("mu", v, 0.02), "Y": _pe("Y", 0.5, 0.01)} for e, v in values.items()}
    joint = {"mu__a": _pe("mu__a", 0.11, 0.01), "mu__b": _pe("mu__b", 0.25, 0.01), "Y": _pe("Y", 0.5, 0.005)}
    rows = {(r.parameter, r.group): r for r in replicate_scatter(joint, separate, groups, per_group)}
    a = rows[("mu", "a")]
    assert a.experiments == ("a1", "a2", "a3") and a.joint_name == "mu__a" and a.n == 3
    sd_a = np.std(np.log10([0.10, 0.11, 0.12]), ddof=1)
    assert a.sd_between == pytest.approx(sd_a)
    assert a.excess == pytest.approx(sd_a / (np.sqrt(3) * 0.01))
    lo, hi = a.joint_ci95
    assert a.inside_ci == sum(lo <= v <= hi for v in (0.10, 0.11, 0.12))
    b = rows[("mu", "b")]
    assert b.inside_ci == 0 and b.excess > 5  # 0.2 and 0.3 around 0.25 ± 2 %: far more than the noise
    shared = rows[("Y", None)]
    assert shared.experiments == tuple(values) and shared.sd_between == 0.0 and shared.inside_ci == 5


# ------------------------------------------------------------------------- many experiments
def test_off_grid_measurement_times_are_interpolated_like_np_interp():
    """The screening cache reads measurements between its grid points by linear interpolation of
    every sample at once; it equals ``np.interp`` per sample and output (held constant outside)."""
    from igbt_core.estimation.screening import interpolate_on_grid

    rng = np.random.default_rng(0)
    grid = np.sort(np.r_[0.0, rng.uniform(0, 10, 40), 10.0])
    y = rng.normal(size=(7, grid.size, 3))
    y[2, 5, 1] = np.nan  # a failed sample's value stays undetermined nearby
    t = np.r_[-1.0, grid[3], 0.5 * (grid[10] + grid[11]), rng.uniform(0, 10, 20), 12.0]
    got = interpolate_on_grid(grid, y, t)
    want = np.array([[np.interp(t, grid, y[i, :, j]) for j in range(3)] for i in range(7)]).transpose(0, 2, 1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_reranking_off_grid_measurements_uses_the_cached_trajectories():
    from igbt_core.estimation.sampling import latin_hypercube_log10
    from igbt_core.estimation.screening import ScreeningCache
    from igbt_core.estimation.summary import dense_grid

    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2"]}})
    raw = _grouped_experiments(["s1", "s2"])
    exps = cfg.assign_groups(raw)
    lo, hi = np.array(cfg.model.lower_bounds), np.array(cfg.model.upper_bounds)
    samples = latin_hypercube_log10(20, lo, hi, np.random.default_rng(2))
    model = compile_model(cfg.model)
    cache = ScreeningCache.build(model, [e.with_t_out(dense_grid(e).tolist()) for e in exps], samples,
                                 constants=dict(cfg.model.constants))
    meas = [replace(m, t=m.t + 0.013) for m in _synthetic(cfg, raw, np.random.default_rng(5))]  # off the grid
    prob = Problem(cfg.model, exps, meas, cfg.noise)
    ranked = cache.rank(prob)
    assert ranked.interpolated
    fresh_phi, _ = prob.objectives_from(prob.simulate(samples).y)
    ok = np.isfinite(fresh_phi) & ranked.feasible
    assert ok.sum() >= 10
    # interpolation error only: the ranking agrees with simulating at the measurement times
    np.testing.assert_allclose(ranked.phi[ok], fresh_phi[ok], rtol=0.02)


def test_igbt_fit_on_a_grouped_dataset_tightens_each_groups_parameter(tmp_path, capsys):
    """``igbt fit --dataset`` with ``per_group`` in the study config: the expanded names, and M_id
    with the group indicators known (each μ_max__g tightened by the outputs that identify μ_max)."""
    import json

    from igbt_core.study.dataset import save_dataset
    from service.cli import main

    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2"]}})
    exps = _grouped_experiments(["s1", "s2"])
    save_dataset(tmp_path, exps, _synthetic(cfg, exps, np.random.default_rng(8)))
    (tmp_path / "study.json").write_text(json.dumps({"per_group": {"mu_maxX": ["s1", "s2"]}}))
    rc = main(["fit", "--dataset", str(tmp_path), "--model", "fedbatch", "--config", str(tmp_path / "study.json"),
               "--method", "M5", "--nsim", "40", "--nref", "1", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["parameters"]) == set(cfg.model.parameter_names)
    box = out["tightened_bounds"]
    for g in ("s1", "s2"):  # the generic rank test (indicators unknown) would give no output here
        assert box["contributors"][cfg.model.parameter_names.index(f"mu_maxX__{g}")] == ["c_S", "c_X", "c_P"]
