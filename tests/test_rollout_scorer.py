"""RolloutErrorScorer: hand-computed scores, windows, model selection over trajectories."""

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV, GroupKFold, cross_validate

from sknhgp import NonholonomicGPRegressor
from sknhgp.metrics import ConstraintViolationScorer, RolloutErrorScorer

DT = 0.1


class Field:
    """q' = u + bias, for X = [q, u] with two states and two inputs."""

    def __init__(self, bias=(0.0, 0.0)):
        self.bias = np.asarray(bias)

    def predict(self, X):
        return X[:, 2:] + self.bias


def integrator_log(n_rows, u=(1.0, -0.5), start=(0.0, 0.0)):
    """The exact log of q' = u (constant), [q, u] every DT."""
    t = DT * np.arange(n_rows)[:, None]
    return np.hstack([np.asarray(start) + t * np.asarray(u), np.tile(u, (n_rows, 1))])


def test_the_exact_field_scores_zero():
    X = integrator_log(20)
    assert -1e-9 < RolloutErrorScorer(DT, n_states=2, window=5)(Field(), X) <= 0


@pytest.mark.parametrize(
    ("n_rows", "window", "steps"),
    [
        (10, None, list(range(10))),  # one rollout: Delta = 0.3 t over all times
        (10, 5, [0, 1, 2, 3, 4] * 2),  # each window starts again from the logged state
        (12, 5, [0, 1, 2, 3, 4] * 2 + [0, 1]),  # a last window of two rows counts
        (11, 5, [0, 1, 2, 3, 4] * 2),  # one of a single row has nothing to roll out
    ],
)
def test_a_biased_field_scores_its_drift_over_the_windows(n_rows, window, steps):
    # a constant velocity error of norm 0.3 puts the rollout 0.3 t off at time t
    scorer = RolloutErrorScorer(DT, n_states=2, window=window)
    expected = -0.3 * DT * np.mean(steps)
    assert scorer(Field((0.3, 0.0)), integrator_log(n_rows)) == pytest.approx(expected, rel=1e-6)


@settings(max_examples=25, deadline=None)
@given(n_rows=st.integers(2, 30), window=st.integers(2, 12), drift=st.floats(-1, 1))
def test_windows_rolled_out_together_score_as_one_by_one(n_rows, window, drift):
    X = integrator_log(n_rows, u=(1.0, drift))
    field = Field((0.2, -0.1 * drift))
    pieces = [X[start : start + window] for start in range(0, n_rows, window)]
    pieces = [piece for piece in pieces if len(piece) >= 2]
    one_by_one = RolloutErrorScorer(DT, n_states=2)
    expected = sum(one_by_one(field, p) * len(p) for p in pieces) / sum(map(len, pieces))
    together = RolloutErrorScorer(DT, n_states=2, window=window)(field, X)
    assert together == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_inputs_are_replayed_and_dims_select_the_position():
    # u changes linearly in time: the logged state is quadratic, replayed exactly
    t = DT * np.arange(8)
    u = np.c_[t, np.ones_like(t)]
    X = np.c_[t**2 / 2, t, u]
    assert -1e-7 < RolloutErrorScorer(DT, n_states=2)(Field(), X) <= 0
    # only the second coordinate counts with dims=(1,): a bias on the first is not seen
    assert -1e-7 < RolloutErrorScorer(DT, n_states=2, dims=(1,))(Field((0.5, 0.0)), X) <= 0


def test_without_inputs_every_column_is_state():
    class Rotation:
        def predict(self, X):
            return np.c_[-X[:, 1], X[:, 0]]

    t = DT * np.arange(30)
    X = np.c_[np.cos(t), np.sin(t)]
    assert -1e-5 < RolloutErrorScorer(DT, window=10)(Rotation(), X) <= 0


def test_survives_pickle_and_says_what_it_is():
    scorer = RolloutErrorScorer(DT, n_states=2, window=5)
    again = pickle.loads(pickle.dumps(scorer))
    X = integrator_log(10)
    assert again(Field((0.3, 0.0)), X) == scorer(Field((0.3, 0.0)), X)
    assert repr(again) == (
        "RolloutErrorScorer(dt=0.1, n_states=2, window=5, dims=(0, 1), rtol=1e-06, atol=1e-08, "
        "method='RK45')"
    )


def test_a_stiff_field_is_scored_with_an_implicit_method():
    class Stiff:  # q' = -1e6 (q - 1): the planar states relax to (1, 1) at once
        def predict(self, X):
            return -1e6 * (X - 1.0)

    X = np.ones((11, 2))
    X[0] = 0.0
    # RK45 crawls through it in steps of about 1e-6 (27 s over 1 s, an outside probe)
    score = RolloutErrorScorer(DT, method="Radau")(Stiff(), X)
    # the log jumps to (1, 1) at the first sample; the rollout is there within 1e-5 s
    assert -1e-4 < score <= 0


def exact_prior(X):
    return X[:, 2:]


def biased_prior(X):
    return X[:, 2:] + [0.3, 0.0]


def trajectories():
    """Three logged trajectories of q' = u under different commands, and their ids."""
    logs = [
        integrator_log(10, u, s) for u, s in [((1, 0), (0, 0)), ((0, 1), (1, 0)), ((1, 1), (0, 1))]
    ]
    X = np.concatenate(logs)
    return X, X[:, 2:].copy(), np.repeat([0, 1, 2], 10)


def prior_only(prior):
    zero = C(0.0, "fixed") * RBF(1.0, "fixed") + WhiteKernel(1e-2, "fixed")
    return NonholonomicGPRegressor(zero, prior_mean=prior, n_targets=2)


def test_cross_validate_over_trajectories_scores_each_held_out_one():
    X, y, groups = trajectories()
    scorer = RolloutErrorScorer(DT, n_states=2, window=10)
    scores = cross_validate(
        prior_only(biased_prior), X, y, groups=groups, cv=GroupKFold(3), scoring=scorer
    )["test_score"]
    np.testing.assert_allclose(scores, -0.3 * DT * np.mean(range(10)), rtol=1e-6)


def test_grid_search_chooses_the_model_that_rolls_out_best():
    X, y, groups = trajectories()
    search = GridSearchCV(
        prior_only(exact_prior),
        {"prior_mean": [biased_prior, exact_prior]},
        scoring=RolloutErrorScorer(DT, n_states=2, window=10),
        cv=GroupKFold(3),
    ).fit(X, y, groups=groups)
    assert search.best_params_["prior_mean"] is exact_prior
    assert search.best_score_ > -1e-6


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"dt": 0.0}, "dt must be a positive"),
        ({"dt": DT, "n_states": 5}, "n_states must be an integer from 1 to the 4"),
        ({"dt": DT, "n_states": 2.0}, "n_states must be an integer"),
        ({"dt": DT, "window": 1}, "window must be an integer of at least 2"),
        ({"dt": True}, "dt must be a positive"),
        ({"dt": DT, "n_states": True}, "n_states must be an integer"),
        ({"dt": DT, "window": True}, "window must be an integer"),
        ({"dt": DT, "rtol": 0.0, "atol": 0.0}, "rtol must be a positive finite number"),
        ({"dt": DT, "rtol": np.nan}, "rtol must be a positive finite number"),
        ({"dt": DT, "atol": -1.0}, "atol must be a finite number >= 0"),
    ],
)
def test_bad_parameters_are_named(params, message):
    with pytest.raises(ValueError, match=message):
        RolloutErrorScorer(**params)(Field(), integrator_log(10))


def test_a_single_row_cannot_be_rolled_out():
    with pytest.raises(ValueError, match="at least 2 rows"):
        RolloutErrorScorer(DT, n_states=2)(Field(), integrator_log(1))


def test_a_log_with_nan_is_refused_not_scored_nan():
    log = integrator_log(10)
    log[3, 0] = np.nan
    with pytest.raises(ValueError, match=r"X has NaN or inf in 1 of 10 rows \(first at row 3\)"):
        RolloutErrorScorer(DT, n_states=2, window=5)(Field(), log)


def test_a_pipeline_selecting_columns_by_name_sees_dataframes():
    """The rolled-out states reach predict with X's column names (state and inputs)."""
    pd = pytest.importorskip("pandas")
    from sklearn.compose import ColumnTransformer
    from sklearn.linear_model import LinearRegression
    from sklearn.pipeline import make_pipeline

    X = pd.DataFrame(integrator_log(20), columns=["q0", "q1", "u0", "u1"])
    y = X[["u0", "u1"]].to_numpy()
    model = make_pipeline(
        ColumnTransformer([("u", "passthrough", ["u0", "u1"])]), LinearRegression()
    ).fit(X, y)
    assert -1e-9 < RolloutErrorScorer(DT, n_states=2, window=5)(model, X) <= 0


def test_a_wrong_n_states_names_the_estimator_and_n_states():
    # Field returns two velocities: with n_states=3 the rollout expects three
    scorer = RolloutErrorScorer(DT, n_states=3)
    with pytest.raises(
        ValueError,
        match=r"^estimator\.predict\(X\) must return .*\(5, 3\), n the 3 "
        r"state\(s\) of X\[:, :n_states\], for X of shape \(5, 4\)",
    ):
        scorer(Field(), integrator_log(5))


@pytest.mark.parametrize(
    "constraint, error, message",
    [
        (np.ones((1, 1, 2)), TypeError, "constraint must be callable"),
        (lambda X: 1 / 0, ValueError, r"constraint\(X\) raised ZeroDivisionError"),
        (lambda X: (np.ones((len(X), 1, 2)),) * 3, ValueError, r"must return A of shape \(n_s"),
        (lambda X: np.ones((len(X), 1, 3)), ValueError, r"A of shape \(5, 'k', 2\) for pre"),
        (lambda X: np.full((len(X), 1, 2), np.nan), ValueError, "returned NaN or inf"),
    ],
    ids=["not callable", "raises", "three-tuple", "wrong n", "NaN"],
)
def test_a_bad_constraint_of_the_violation_scorer_is_named(constraint, error, message):
    X = integrator_log(5)[:, :2]
    with pytest.raises(error, match=message):
        ConstraintViolationScorer(constraint)(Field(), np.hstack([X, X]))


def test_the_violation_scorer_passes_the_constraint_a_copy_of_x():
    def writing(X):
        A = np.tile([[[1.0, -1.0]]], (len(X), 1, 1))
        X[:] = np.nan  # the scorer's X, were it given
        return A

    X = integrator_log(5)
    assert ConstraintViolationScorer(writing)(Field(), X) == pytest.approx(-1.5)  # u1 - u2
    assert np.isfinite(X).all()


def test_a_short_manoeuvre_after_a_rest_is_scored():
    # at rest the integrator's error estimate is zero: one integration over the
    # log stepped past the manoeuvre, and the true field scored as one that
    # never moves (probe 20)
    u = np.zeros((61, 2))
    u[40:44] = (1.0, 0.5)
    q = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (u[1:] + u[:-1]) * DT, axis=0)])
    X = np.hstack([q, u])
    scorer = RolloutErrorScorer(DT, n_states=2)
    assert -1e-9 < scorer(Field(), X) <= 0

    class Still:
        def predict(self, X):
            return np.zeros((len(X), 2))

    assert scorer(Still(), X) < -0.1


def test_a_transposed_prediction_is_refused_even_with_as_many_windows_as_states():
    # two windows of ten rows, two states: the rollout's one call per stage asks
    # two points, and a transposed (2, 2) output fitted its shape (probe 20)
    class Transposed:
        def predict(self, X):
            return Field().predict(X).T

    with pytest.raises(ValueError, match=r"estimator.predict\(X\) must return"):
        RolloutErrorScorer(DT, n_states=2, window=10)(Transposed(), integrator_log(20))
