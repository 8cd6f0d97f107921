"""The rolling-disk demonstration reproduces the paper's claims; examples run."""

import importlib.util
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def disk_demo():
    demo = load("plot_rolling_disk")
    metrics, curves = demo.compare(list(range(5)), verbose=False)
    means = {
        model: {key: np.mean([run[key] for run in runs]) for key in runs[0]}
        for model, runs in metrics.items()
    }
    return demo, means, curves


NH_MODELS = ["NH GP", "NH GP, adapted coordinates"]
STANDARD = "standard GP (per output)"


def test_nh_gp_halves_the_field_error(disk_demo):
    _, means, _ = disk_demo
    for model in NH_MODELS:
        assert means[model]["mean field error"] <= 0.6 * means[STANDARD]["mean field error"]


def test_nh_gp_is_exactly_admissible_and_the_standard_gp_is_not(disk_demo):
    _, means, _ = disk_demo
    for model in NH_MODELS:
        assert means[model]["max constraint violation"] <= 1e-12
    assert means[STANDARD]["max constraint violation"] > 1e-2


def test_trajectory_errors(disk_demo):
    _, means, _ = disk_demo
    adapted = means["NH GP, adapted coordinates"]
    assert adapted["mean planar error"] < means[STANDARD]["mean planar error"]
    for model in NH_MODELS:
        assert means[model]["final planar error"] < means["nominal"]["final planar error"]


def test_why_the_planar_error_gains_less_than_the_field_error(disk_demo):
    """The constraint ties (x', y') to theta' but says nothing of the heading rate
    phi', which drives the planar drift: the NH GP cuts the planar-velocity error,
    not the heading-rate error."""
    _, means, _ = disk_demo
    for model in NH_MODELS:
        assert means[model]["mean planar-velocity error"] < 0.5 * means[STANDARD]["mean planar-velocity error"]
        assert means[model]["mean heading-rate error"] > 0.8 * means[STANDARD]["mean heading-rate error"]


def test_figures_are_saved(disk_demo, tmp_path):
    pytest.importorskip("matplotlib")
    demo, _, curves = disk_demo
    paths = demo.plot(curves, tmp_path)
    assert [p.name for p in paths] == [
        "rolling_disk_trajectories.png", "rolling_disk_planar_error.png",
        "rolling_disk_constraint_violation.png", "rolling_disk_field_error.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in paths)


@pytest.mark.parametrize("script", ["quickstart.py", "plot_kinematic_car.py"])
def test_other_examples_run(script, tmp_path, monkeypatch, capsys):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [script])
    runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    assert "max |A f|" in capsys.readouterr().out
