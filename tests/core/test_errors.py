"""The core's error tree: every bad-input error is an ``IgbtError`` (a ``ValueError``) carrying
``field`` and ``message`` as attributes, survives pickling, and is importable where it used to be."""

from __future__ import annotations

import pickle

import pytest

import igbt_core.errors as errors
from igbt_core.errors import ConfigError, DatasetError, ExperimentError, ExpressionError, IgbtError, SpecError
from igbt_core.estimation.config import StudyConfig
from igbt_core.models import fedbatch


def test_the_exported_names_are_pinned() -> None:
    assert sorted(errors.__all__) == [
        "ConfigError", "DatasetError", "ExperimentError", "ExpressionError", "IgbtError", "SpecError"]


def test_the_old_import_locations_name_the_same_classes() -> None:
    import igbt_core.models as models
    import igbt_core.models.expr as expr
    import igbt_core.models.spec as spec
    import igbt_core.simulate as simulate
    import igbt_core.simulate.experiment as experiment

    assert models.SpecError is spec.SpecError is SpecError
    assert models.ExpressionError is expr.ExpressionError is ExpressionError
    assert simulate.ExperimentError is experiment.ExperimentError is ExperimentError


@pytest.mark.parametrize("exc", [
    SpecError("invalid or reserved name", field="states.t", token="t"),
    ExpressionError("unknown symbol: 'q'", field="rates.r", token="q"),
    ExperimentError("must be finite", field="initial_state.V"),
    ConfigError("must be between 10 and 20000", field="n_sim"),
    DatasetError("unknown experiment 'X'", field="measurements.csv line 4"),
])
def test_every_error_carries_field_and_message_and_survives_pickling(exc: IgbtError) -> None:
    assert isinstance(exc, IgbtError) and isinstance(exc, ValueError)
    assert str(exc) == f"{exc.field}: {exc.message}"
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is type(exc) and back.field == exc.field and back.message == exc.message
    assert str(back) == str(exc) and getattr(back, "token", None) == getattr(exc, "token", None)


def test_a_message_with_a_colon_is_kept_whole() -> None:
    exc = ExpressionError("unknown symbol: 'q'", token="q")  # no field: the whole expression
    assert exc.field == "" and exc.message == "unknown symbol: 'q'" and str(exc) == "unknown symbol: 'q'"


def test_with_field_moves_an_error_under_a_prefix() -> None:
    exc = SpecError("unknown symbol: 'q'", field="rates.r", token="q")
    moved = exc.with_field(f"model.{exc.field}")
    assert isinstance(moved, SpecError) and moved.field == "model.rates.r" and moved.token == "q"
    assert moved.message == exc.message and str(moved) == "model.rates.r: unknown symbol: 'q'"


def test_study_config_errors_name_the_field() -> None:
    noise = StudyConfig.default().noise
    with pytest.raises(ConfigError) as info:
        StudyConfig(model=fedbatch(), noise=noise, n_sim=5)
    assert info.value.field == "n_sim" and info.value.message == "must be between 10 and 20000"
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json({"n_sim": 100, "n_bets": 3})
    assert info.value.field == "n_bets" and info.value.message == "unknown field"
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json({"n_ref": 2.5})
    assert info.value.field == "n_ref"
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json({"noise": {"a": {"c_S": 0.1}}})
    assert info.value.field == "noise"
    with pytest.raises(SpecError) as spec_info:
        StudyConfig.from_json({"model": "nope"})
    assert spec_info.value.field == "model"


def test_study_config_json_without_the_model_round_trips_with_the_model_passed_in() -> None:
    config = StudyConfig(model=fedbatch(), noise=StudyConfig.default().noise, n_sim=60, m_id="table3", seed=3)
    stored = config.to_json(include_model=False)
    assert "model" not in stored
    assert StudyConfig.from_json(stored, model=config.model) == config
    assert StudyConfig.from_json(config.to_json()) == config
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json(config.to_json(), model=config.model)
    assert info.value.field == "model"


def test_an_unknown_diagnosis_option_is_a_config_error_naming_it():
    from igbt_core.discovery import improvement_report
    from igbt_core.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        improvement_report(None, None, options={"bogus": 1.0})  # checked before anything is computed
    assert info.value.field == "options.bogus"
    assert info.value.message == "unknown option"
