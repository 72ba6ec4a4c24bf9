"""igbt_core's curated surface: every exported name resolves, and the list is pinned."""

import subprocess
import sys

import igbt_core


def test_every_exported_name_resolves():
    for name in igbt_core.__all__:
        assert getattr(igbt_core, name) is not None, name


def test_exports_are_pinned():
    assert set(igbt_core.__all__) == {
        "ConfigError", "DatasetError", "DesignResult", "EFFECTS", "Estimate", "Experiment", "ExperimentError",
        "ExpressionError", "IgbtError", "Measurement", "ModelSpec", "NoiseModel", "OnlineState", "Problem",
        "SimulationResult", "SpecError", "StudyConfig", "analyse_improvements", "apply_effect", "case_study",
        "compile_model", "design_experiment", "diagnose", "execute", "fedbatch", "fedbatch_haldane", "fim_analysis",
        "get_builtin", "identify", "load_dataset", "preset", "reidentify", "simulate", "structural_identifiability",
    }


def test_the_error_tree_imports_without_the_numerics():
    code = "import sys, igbt_core.errors; print('numba' in sys.modules, 'sympy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
