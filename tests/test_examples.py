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


@pytest.fixture(scope="module")
def second_order_demo():
    demo = load("plot_second_order")
    results = demo.compare(list(range(3)), verbose=False)
    means = {
        system: {
            model: {key: np.mean([run[key] for run in runs]) for key in runs[0]}
            for model, runs in result["metrics"].items()
        }
        for system, result in results.items()
    }
    return demo, results, means


def test_second_order_nh_gps_are_exactly_admissible_and_roll_out_better(second_order_demo):
    _, _, means = second_order_demo
    for system in ("rolling disk", "unicycle"):
        standard = means[system]["standard GP"]
        assert standard["max violation"] > 1e-2
        for model in ("NH GP, Euclidean", "NH GP, Gauss"):
            assert means[system][model]["max violation"] <= 1e-12
            assert means[system][model]["final rollout error"] < standard["final rollout error"]
    disk = means["rolling disk"]
    for model in ("NH GP, Euclidean", "NH GP, Gauss"):
        assert disk[model]["acceleration error"] < 0.8 * disk["standard GP"]["acceleration error"]
        assert disk[model]["mean rollout error"] < 0.5 * disk["standard GP"]["mean rollout error"]


def test_the_unicycles_gauss_projector_is_its_euclidean_one(second_order_demo):
    """M = diag(m, m, J) and constraint forces without a heading part: P_M = P."""
    _, _, means = second_order_demo
    gauss, euclid = means["unicycle"]["NH GP, Gauss"], means["unicycle"]["NH GP, Euclidean"]
    for key in gauss:
        assert gauss[key] == pytest.approx(euclid[key], rel=1e-6, abs=1e-12)


def test_learned_constants_recover_the_truth_and_guessed_ones_do_not(second_order_demo):
    _, results, means = second_order_demo
    radii = [c["constraint__radius"] for c in
             results["rolling disk"]["constants"]["NH GP, Gauss, learned constants"]]
    assert np.mean(radii) == pytest.approx(1.0, abs=0.03)  # from a guess of 0.8
    skews = [c["constraint__skew"] for c in
             results["unicycle"]["constants"]["NH GP, Gauss, learned constants"]]
    assert abs(np.mean(skews)) < 0.05  # from a guess of 0.15
    # a 20% wrong radius costs the disk 3x, a 0.15 rad skew the unicycle 1.5x
    for system, factor in (("rolling disk", 2.0), ("unicycle", 1.3)):
        guessed = means[system]["NH GP, Gauss, guessed constants"]
        learned = means[system]["NH GP, Gauss, learned constants"]
        assert guessed["acceleration error"] > factor * learned["acceleration error"]
        assert guessed["max violation"] > 5 * learned["max violation"]


def test_second_order_table_and_figure(second_order_demo, tmp_path):
    pytest.importorskip("matplotlib")
    demo, results, _ = second_order_demo
    text = demo.table(results)
    assert "| NH GP, Gauss, learned constants |" in text and "learned constraint__radius" in text
    path = demo.plot(results, tmp_path)
    assert path.name == "second_order_rollouts.png" and path.stat().st_size > 10_000
