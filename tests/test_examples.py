"""The rolling-disk demonstration reproduces the paper's claims; examples run."""

import contextlib
import io
import os
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

# demonstrations: minutes; their module-scoped runs once, on one xdist worker
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_examples")]

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name, *argv, directory):
    """Run an example as ``python examples/<name>.py *argv`` in ``directory``:
    its namespace and what it printed."""
    saved, printed, cwd = sys.argv, io.StringIO(), os.getcwd()
    sys.argv = [f"{name}.py", *argv]
    os.chdir(directory)
    try:
        with contextlib.redirect_stdout(printed):
            namespace = runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name="__main__")
    finally:
        sys.argv = saved
        os.chdir(cwd)
    return namespace, printed.getvalue()


@pytest.fixture(scope="module")
def disk_demo(tmp_path_factory):
    """The rolling-disk example as a user runs it, on 5 seeds: its results and output."""
    pytest.importorskip("matplotlib")
    output = tmp_path_factory.mktemp("figures")
    namespace, printed = run_example(
        "plot_rolling_disk", "--seeds", "5", "--output-dir", str(output), directory=output
    )
    return namespace, printed, output


def means(metrics):
    return {
        model: {key: np.mean([run[key] for run in runs]) for key in runs[0]}
        for model, runs in metrics.items()
    }


NH_MODELS = ["NH GP", "NH GP, adapted coordinates"]
STANDARD = "standard GP (per output)"


def test_the_nominal_row_is_the_papers(disk_demo):
    nominal = disk_demo[0]["headline"]["nominal"][0]
    assert nominal["mean planar error"] == pytest.approx(0.449343, abs=1e-3)
    assert nominal["final planar error"] == pytest.approx(1.302615, abs=1e-3)


@pytest.mark.parametrize("table", ["headline", "long"])
def test_nh_gps_halve_the_field_error_and_are_exactly_admissible(disk_demo, table):
    result = means(disk_demo[0][table])
    for model in NH_MODELS:
        assert result[model]["mean field error"] <= 0.6 * result[STANDARD]["mean field error"]
        assert result[model]["max constraint violation"] <= 1e-12
    assert result[STANDARD]["max constraint violation"] > 1e-2


def test_headline_trajectory_errors(disk_demo):
    result = means(disk_demo[0]["headline"])
    for model in NH_MODELS:
        assert result[model]["mean planar error"] < result[STANDARD]["mean planar error"]
        assert result[model]["final planar error"] < result["nominal"]["final planar error"]
        assert result[model]["final planar error"] < result[STANDARD]["final planar error"]


def test_the_pooled_output_covariance_is_admissible_and_beats_the_standard_gp(disk_demo):
    result = means(disk_demo[0]["headline"])
    learned = result["NH GP, pooled"]
    assert learned["max constraint violation"] <= 1e-12
    assert learned["mean planar error"] < result[STANDARD]["mean planar error"]
    assert learned["mean field error"] < result[STANDARD]["mean field error"]


def test_the_heading_rate_drives_the_planar_error(disk_demo):
    """The constraint ties (x', y') to theta' and says nothing of phi': with the
    true heading rate the NH GPs track the path 3x better than the standard GP,
    with only the heading rate learned they keep their whole planar error."""
    result = means(disk_demo[0]["headline"])
    standard = result[STANDARD]
    for model in NH_MODELS:
        nh = result[model]
        assert nh["planar-velocity error"] < 0.5 * standard["planar-velocity error"]
        assert nh["planar error, true phi'"] < 0.5 * standard["planar error, true phi'"]
        assert nh["planar error, only phi' learned"] > 0.8 * nh["mean planar error"]


def test_the_adapted_heading_model_is_the_standard_gps(disk_demo):
    """nu_2 = phi' for the disk: the adapted GP of nu_2 is the standard GP of
    output 3, so their heading-rate errors agree seed by seed, while their
    rolling-rate models (and planar errors) differ."""
    headline = disk_demo[0]["headline"]
    for adapted, standard in zip(headline["NH GP, adapted coordinates"], headline[STANDARD]):
        for key in ("heading-rate bias", "planar error, only phi' learned"):
            # two default L-BFGS-B runs on data equal to rounding (nu_2 = B^+ y by an
            # SVD) stop within its rule (pgtol 1e-5), not at one point; that the two
            # reach one optimum is test_adapted's, run to convergence
            assert adapted[key] == pytest.approx(standard[key], rel=1e-3, abs=1e-6)
        assert adapted["mean planar error"] != pytest.approx(
            standard["mean planar error"], rel=1e-3
        )


def test_figures_are_saved_and_no_absolute_path_is_printed(disk_demo):
    _, printed, output = disk_demo
    names = ["trajectories", "planar_error", "constraint_violation", "field_error", "summary"]
    paths = [output / f"rolling_disk_{name}.png" for name in names]
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert "Table 2" in printed and str(output.parent) not in printed


def test_the_options_fall_back_to_the_defaults_in_a_notebook(disk_demo, monkeypatch):
    """In Jupyter sys.argv is the kernel's: the example must not fail on it."""
    monkeypatch.setattr(sys, "argv", ["ipykernel_launcher.py", "-f", "kernel-1.json"])
    assert disk_demo[0]["options"]().seeds == 10


@pytest.mark.parametrize("name", ["quickstart", "plot_kinematic_car"])
def test_other_examples_run(name, tmp_path):
    pytest.importorskip("matplotlib")
    assert "max |A f|" in run_example(name, directory=tmp_path)[1]


@pytest.fixture(scope="module")
def second_order_demo(tmp_path_factory):
    pytest.importorskip("matplotlib")
    # the README table's 5 seeds
    demo, _ = run_example(
        "plot_second_order",
        "--seeds",
        "5",
        "--quiet",
        directory=tmp_path_factory.mktemp("second_order"),
    )
    results = demo["results"]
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
    radii = [
        c["constraint__radius"]
        for c in results["rolling disk"]["constants"]["NH GP, Gauss, learned constants"]
    ]
    assert np.mean(radii) == pytest.approx(1.0, abs=0.03)  # from a guess of 0.8
    skews = [
        c["constraint__skew"]
        for c in results["unicycle"]["constants"]["NH GP, Gauss, learned constants"]
    ]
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
    text = demo["table"](results)
    assert "| NH GP, Gauss, learned constants |" in text and "learned constraint__radius" in text
    path = demo["plot"](results, tmp_path)
    assert path.name == "second_order_rollouts.png" and path.stat().st_size > 10_000


def test_the_log_to_controller_example_closes_the_loop(tmp_path):
    """One seed of the gallery's control example, as a user runs it: the NH GP
    learned from positions alone tracks better than the standard GP and the
    nominal model, and the loop it predicts is admissible."""
    pytest.importorskip("matplotlib")
    namespace, printed = run_example(
        "plot_log_to_controller", "--seeds", "1", "--output-dir", str(tmp_path), directory=tmp_path
    )
    rows = {name: np.array(values)[0] for name, values in namespace["rows"].items()}
    nh, standard = rows["NH GP, from positions"], rows["standard GP, from positions"]
    # field error, rollout error, tracking error, mean |A f| along the predicted loop
    assert np.all(nh[:3] < standard[:3]) and np.all(nh[:3] < rows["nominal"][:3])
    assert nh[3] < 1e-12 and standard[3] > 1e-4
    assert (tmp_path / "log_to_controller.png").exists()
    assert "tracking error" in printed


def test_the_discovery_example_finds_every_constraint(tmp_path):
    """One seed of the gallery's discovery example: the true k and D_q on every
    system, and the NH GP on the discovered constraint close to the true one's."""
    pytest.importorskip("matplotlib")
    namespace, printed = run_example(
        "plot_constraint_discovery",
        "--seeds",
        "1",
        "--output-dir",
        str(tmp_path),
        directory=tmp_path,
    )
    for name, rows in namespace["results"].items():
        # found, angle, then (field, rollout) errors: standard, NH discovered,
        # NH true, adapted on the discovered basis
        found, angle = rows[0][:2]
        _, discovered, true, adapted = rows[0][2::2]
        assert found == 1 and angle < 0.05, name
        assert discovered < 1.5 * true + 1e-3, name  # field error
        assert np.isfinite(adapted), name
    assert (tmp_path / "constraint_discovery.png").exists()
    assert "NH disc." in printed and "adapted" in printed


def test_the_rosbag_example_learns_the_robot_from_its_bags(tmp_path):
    pytest.importorskip("matplotlib")
    pytest.importorskip("rosbags")
    namespace, printed = run_example(
        "plot_rosbag_to_model", "--output-dir", str(tmp_path), directory=tmp_path
    )
    assert "commands held as applied: True" in printed
    errors = {
        line[:20].strip(): float(line.split("mean planar error")[1].split()[0])
        for line in printed.splitlines()
        if "mean planar error" in line
    }
    assert errors["NH GP from the bag"] < 0.5 * errors["nominal model"]
    assert namespace["violation"] < 1e-12
    assert (tmp_path / "rosbag_to_model.png").exists()


def test_the_online_example_improves_as_it_drives(tmp_path):
    """The gallery's online example: after 40 s of driving, the model learned by
    partial_fit beats the nominal model and its own first fit on the held-out
    drive, the sparse model follows the exact one, and both are admissible."""
    pytest.importorskip("matplotlib")
    namespace, printed = run_example(
        "plot_online_learning", "--output-dir", str(tmp_path), directory=tmp_path
    )
    history, nominal = namespace["history"], np.array(namespace["nominal"])
    exact, sparse = np.array(history["exact"]), np.array(history["sparse"])
    # (field error, 2 s rollout error) after every 5 s of driving
    assert history["samples"][-1] == len(namespace["X_stream"])
    assert np.all(exact[-1] < 0.6 * nominal) and np.all(exact[-1] < 0.8 * exact[0])
    np.testing.assert_allclose(sparse, exact, rtol=0.05)
    assert namespace["violation"].max() < 1e-12
    assert (tmp_path / "online_learning.png").exists()
    assert "2 s rollout error" in printed and str(tmp_path) not in printed


def test_the_physics_disk_example_learns_what_the_kinematic_model_misses(tmp_path):
    """The gallery's MuJoCo example: every GP rolls out closer to the simulated
    disk than the kinematic prior alone, the NH GPs' field error is below the
    standard GP's, and the NH GP on the prior is admissible to rounding."""
    pytest.importorskip("matplotlib")
    pytest.importorskip("mujoco")
    namespace, printed = run_example(
        "plot_physics_disk", "--output-dir", str(tmp_path), directory=tmp_path
    )
    errors = {name: (field, planar) for name, field, planar in namespace["rows"]}
    prior = errors.pop("kinematic prior alone")
    assert all(planar < 0.5 * prior[1] for _, planar in errors.values())
    standard = errors["standard GP on the prior"][0]
    assert errors["NH GP on the prior"][0] < 0.8 * standard
    assert errors["NH GP alone"][0] < 0.8 * standard
    assert namespace["violation"] < 1e-12
    assert (tmp_path / "physics_disk.png").exists()
    assert str(tmp_path) not in printed
