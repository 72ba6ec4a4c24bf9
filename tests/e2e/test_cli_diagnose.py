"""``igbt diagnose DIR --model fedbatch --json`` on the case study names Haldane on r_X first."""

import json
import subprocess
import sys

from igbt_core.study.dataset import case_study_dataset, save_dataset


def test_diagnose_cli_contract(tmp_path):
    ds = case_study_dataset()
    save_dataset(tmp_path, ds.experiments, ds.measurements)
    out = subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())",
         "diagnose", str(tmp_path), "--model", "fedbatch", "--json"],
        capture_output=True, text=True, timeout=600, check=True,
    )
    report = json.loads(out.stdout)
    assert report["adequate"] is False and report["summary"]
    assert report["failures"]
    first = report["candidates"][0]
    assert (first["effect"], first["target"]) == ("haldane", "r_X")
    for key in ("delta_objective", "lr_p_value", "delta_aic", "delta_bic", "validation_nrmse_change", "new_parameters"):
        assert key in first
    assert first["delta_bic"] < -10
