"""Dataset format: round trip of the case study, errors naming file, line and field."""

import json

import pytest

from igbt_core.simulate import ExperimentError
from igbt_core.study.dataset import case_study_dataset, load_dataset, save_dataset


def test_case_study_roundtrip(tmp_path):
    ds = case_study_dataset()
    save_dataset(tmp_path, ds.experiments, ds.measurements)
    again = load_dataset(tmp_path)
    assert [e.id for e in again.experiments] == ["AV1", "AV2", "CV"]
    assert [e.role for e in again.experiments] == ["fit", "fit", "validate"]
    assert sorted(again.measurements, key=lambda m: (m.experiment_id, m.t, m.output)) == sorted(
        ds.measurements, key=lambda m: (m.experiment_id, m.t, m.output)
    )
    bodies = json.loads((tmp_path / "experiments.json").read_text())
    assert bodies[1]["inputs"] == {"u_S": [[18.0, 96.0, 0.001]]}
    assert bodies[0]["initial_state"] == {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0}
    header = (tmp_path / "measurements.csv").read_text().splitlines()[0]
    assert header == "experiment_id,time,output,value"


def test_errors_name_the_place(tmp_path):
    ds = case_study_dataset()
    save_dataset(tmp_path, ds.experiments, ds.measurements)
    csv = tmp_path / "measurements.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[:3] + ["AV1,abc,c_S,1.0"] + lines[3:]) + "\n")
    with pytest.raises(ValueError, match="line 4"):
        load_dataset(tmp_path)
    csv.write_text("\n".join(lines[:2] + ["ZZ,1,c_S,1.0"]) + "\n")
    with pytest.raises(ValueError, match="unknown experiment"):
        load_dataset(tmp_path)
    bodies = json.loads((tmp_path / "experiments.json").read_text())
    bodies[1]["inputs"]["u_S"][0] = [20.0, 10.0, 0.1]
    (tmp_path / "experiments.json").write_text(json.dumps(bodies))
    with pytest.raises(ExperimentError) as info:
        load_dataset(tmp_path)
    assert info.value.field == "experiments[1].inputs.u_S[0]"
