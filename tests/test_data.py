"""From logs to training pairs: velocities of sampled, noisy, wrapped positions."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

import sknhgp.data as _data
from sknhgp import NonholonomicGPRegressor, rollout
from sknhgp.data import command_rates, velocities_from_positions
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import field_error
from sknhgp.systems import Unicycle

UNICYCLE = Unicycle()


def log(seed, start, sigma=0.01, n=250, horizon=20.0):
    """A unicycle's log: irregular time stamps, noisy positions, wrapped heading."""
    rng = np.random.default_rng(seed)
    t = np.sort(np.r_[0.0, rng.uniform(0, horizon, n - 2), horizon])
    q = rollout(UNICYCLE.true_field, start, t)
    measured = q + sigma * rng.normal(size=q.shape)
    measured[:, 2] = np.angle(np.exp(1j * measured[:, 2]))
    return t, q, measured


def test_velocities_of_a_noisy_wrapped_irregular_log():
    t, q, measured = log(0, (0.0, 0.0, 0.0))
    assert np.ptp(q[:, 2]) > 2 * np.pi  # the heading wraps around
    smooth, velocity, noise = velocities_from_positions(t, measured, angles=[2], trim=10)
    truth = UNICYCLE.true_field(q[10:-10])
    assert np.sqrt(np.mean((velocity - truth) ** 2)) < 0.02  # sigma 0.01 on positions
    np.testing.assert_allclose(smooth[:, 2], q[10:-10, 2], atol=0.02)  # unwrapped
    np.testing.assert_allclose(noise, 0.01, rtol=0.3)
    # the smoothing keeps the constraint nearly: A(q) q' ~ 0
    A = UNICYCLE.constraint(smooth)
    assert np.abs(np.einsum("ikn,in->ik", A, velocity)).mean() < 0.02


def test_a_gp_learned_from_positions_only_is_close_to_one_from_true_velocities():
    starts = [(0.0, 0.0, 0.0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5)]
    logs = [log(seed, start) for seed, start in enumerate(starts)]
    pairs = [velocities_from_positions(t, Q, angles=[2], trim=10) for t, _, Q in logs]
    X = np.vstack([p[0] for p in pairs])
    y = np.vstack([p[1] for p in pairs])
    X_true = np.vstack([q[10:-10] for _, q, _ in logs])
    y_true = UNICYCLE.true_field(X_true)
    kernel = C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]) + WhiteKernel(1e-3)
    rng = np.random.default_rng(1)
    test = X_true[rng.choice(len(X_true), 200, replace=False)]
    errors = {}
    for name, (inputs, targets) in {
        "positions": (X, y),
        "true velocities": (X_true, y_true),
    }.items():
        gp = NonholonomicGPRegressor(kernel, constraint=UNICYCLE.constraint, normalize_y=True)
        if name == "positions":  # smoothing errors are correlated, not white: reported
            with pytest.warns(UserWarning, match="outside D_q"):
                gp.fit(inputs, targets)
        else:
            gp.fit(inputs, targets)
        errors[name] = field_error(gp.predict(test), UNICYCLE.true_field(test)).mean()
    assert errors["positions"] < 0.05
    assert errors["positions"] < 10 * errors["true velocities"] + 0.02


def test_noise_free_positions_recover_the_field():
    """On exact positions (irregular stamps, wrapped heading) the path from a log is
    as good as the true velocities: velocities to 1e-4, the NH GP's field to 1e-3."""
    starts = [(0.0, 0.0, 0.0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5)]
    logs = [log(seed, start, sigma=0.0) for seed, start in enumerate(starts)]
    pairs = [velocities_from_positions(t, Q, angles=[2], trim=10) for t, _, Q in logs]
    X, y = (np.vstack([p[i] for p in pairs]) for i in (0, 1))
    X_true = np.vstack([q[10:-10] for _, q, _ in logs])
    assert np.sqrt(np.mean((y - UNICYCLE.true_field(X_true)) ** 2)) < 1e-4  # measured 1.2e-5
    assert np.abs(X - X_true).max() < 1e-5
    assert max(p[2].max() for p in pairs) < 1e-5  # the noise estimate: none
    kernel = C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]) + WhiteKernel(1e-3)
    gp = NonholonomicGPRegressor(kernel, constraint=UNICYCLE.constraint, normalize_y=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "The optimal value found", ConvergenceWarning)
        gp.fit(X, y)  # the noise level goes to its lower bound: there is none
    test = X_true[np.random.default_rng(1).choice(len(X_true), 200, replace=False)]
    error = field_error(gp.predict(test), UNICYCLE.true_field(test)).mean()
    assert error < 1e-3  # measured 1.5e-4


def test_bad_logs_are_named():
    t = np.linspace(0, 1, 10)
    Q = np.zeros((10, 3))
    with pytest.raises(ValueError, match="strictly increasing"):
        velocities_from_positions(t[::-1], Q)
    with pytest.raises(ValueError, match="shape"):
        velocities_from_positions(t, Q[:5])
    with pytest.raises(ValueError, match="finite"):
        velocities_from_positions(t, np.full((10, 3), np.nan))
    with pytest.raises(ValueError, match="angles"):
        velocities_from_positions(t, Q, angles=[3])
    with pytest.raises(ValueError, match="trim"):
        velocities_from_positions(t, Q, trim=5)


def test_a_sample_logged_twice_is_refused_not_smoothed_into_every_velocity():
    t, _, measured = log(0, (0.0, 0.0, 0.0))
    for gap in (1e-15, 1e-12, 1e-10):  # below rounding of the stamps: one sample, twice
        stamps = np.insert(t, 101, t[100] + gap * t[-1])
        positions = np.insert(measured, 101, measured[100] + 0.01, axis=0)
        with pytest.raises(ValueError, match=r"t\[100\] = .* a sample logged twice.*Merge"):
            velocities_from_positions(stamps, positions, angles=[2])


def test_velocities_do_not_depend_on_the_unit_of_time():
    """Minutes, seconds or milliseconds: the same log gives the same velocities (to
    the smoothing weight's search, 1e-5 of its interval), and a near repeat of a stamp
    (1e-6 of the log) changes nothing."""
    t, q, measured = log(0, (0.0, 0.0, 0.0))
    truth = UNICYCLE.true_field(q[10:-10])
    velocities = {}
    for unit in (1e-3, 1.0, 60.0):
        _, velocity, _ = velocities_from_positions(t / unit, measured, angles=[2], trim=10)
        velocities[unit] = velocity / unit
        assert np.sqrt(np.mean((velocities[unit] - truth) ** 2)) < 0.02
    np.testing.assert_allclose(velocities[1e-3], velocities[1.0], atol=1e-3)
    np.testing.assert_allclose(velocities[60.0], velocities[1.0], atol=1e-3)
    stamps = np.insert(t, 101, t[100] + 1e-6 * t[-1])
    positions = np.insert(measured, 101, measured[100], axis=0)
    _, velocity, _ = velocities_from_positions(stamps, positions, angles=[2], trim=10)
    assert np.sqrt(np.mean((np.delete(velocity, 91, axis=0) - truth) ** 2)) < 0.02


@settings(max_examples=15, deadline=None)
@given(exponent=st.integers(-300, 300))
def test_velocities_do_not_depend_on_the_unit_of_length(exponent):
    """Positions in any unit from 1e-300 to 1e300: the same velocities and noise in
    that unit (to the smoothing weight's search, as for the unit of time), with no
    overflow or underflow on the way (warnings are errors here)."""
    t, _, measured = log(0, (0.0, 0.0, 0.0))
    planar = measured[:, :2]
    _, reference, reference_noise = velocities_from_positions(t, planar, trim=10)
    scale = 10.0**exponent
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, velocity, noise = velocities_from_positions(t, planar * scale, trim=10)
    np.testing.assert_allclose(velocity / scale, reference, rtol=0, atol=1e-4)
    np.testing.assert_allclose(noise / scale, reference_noise, rtol=1e-3)


def test_a_constant_coordinate_has_zero_velocity_and_noise():
    t, _, measured = log(0, (0.0, 0.0, 0.0))
    Q = np.c_[measured[:, 0], np.full(t.size, 1e8)]
    _, velocity, noise = velocities_from_positions(t, Q)
    assert np.all(velocity[:, 1] == 0) and noise[1] == 0


@pytest.mark.parametrize(
    "angles, error, match",
    [
        (2, TypeError, r"angles must be a sequence of columns, e.g. \[2\]"),
        ([1.5], ValueError, "angles must be columns of Q"),
        ([True], ValueError, "angles must be columns of Q"),
        (["2"], ValueError, "angles must be columns of Q"),
        (None, TypeError, r"angles must be a sequence of columns of Q, e.g. \[2\] or \(\)"),
    ],
)
def test_angles_that_are_not_a_sequence_of_columns_are_named(angles, error, match):
    t = np.linspace(0, 1, 10)
    with pytest.raises(error, match=match):
        velocities_from_positions(t, np.zeros((10, 3)), angles=angles)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(1, 3))
def test_command_rates_sum_back_to_the_commands(seed, n_times, n_inputs):
    """Irregular stamps and held commands: rate_k (t_k - t_(k-1)) adds up to
    u_k - u_0, the first rate is 0, and 1-D commands stay 1-D."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 1.0, n_times))
    u = np.repeat(rng.normal(size=(n_times, n_inputs)), rng.integers(1, 3), axis=0)[:n_times]
    rates = command_rates(t, u)
    assert rates.shape == u.shape
    np.testing.assert_array_equal(rates[0], 0.0)
    steps = rates[1:] * np.diff(t)[:, None]
    np.testing.assert_allclose(np.cumsum(steps, axis=0), u[1:] - u[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(command_rates(t, u[:, 0]), rates[:, 0])


@pytest.mark.parametrize(
    "t, u, match",
    [
        ([0.0, 1.0, 1.0], np.zeros((3, 2)), "strictly increasing"),
        ([0.0, 1.0, 2.0], np.zeros((2, 2)), r"u must have shape \(n_times,\) or \(n_times, p\)"),
        ([0.0, 1.0, 2.0], [[0.0], [np.nan], [1.0]], "finite"),
        ([[0.0, 1.0]], np.zeros(2), "t must be 1-D"),
        ([0.0, 1.0], ["a", "b"], "u must be a numeric array"),
        # probe 13b: the spline's message in a function without one; inf and a RuntimeWarning
        ([0.0, 1e-12, 1.0], np.zeros(3), "a rate of a jump over no time"),
        ([0.0, 1e-300], [0.0, 1e300], r"rate at t\[1\] = 1e-300 overflows"),
    ],
)
def test_bad_logs_of_command_rates_are_named(t, u, match):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said by the ValueError alone
        with pytest.raises(ValueError, match=match):
            command_rates(t, u)


def sine_log(t, seed=0, sigma=0.01):
    """q = sin t measured with noise sigma at the stamps t (q' = cos t)."""
    return np.sin(t)[:, None] + sigma * np.random.default_rng(seed).normal(size=(len(t), 1))


@pytest.mark.parametrize(
    "t",
    [
        np.arange(0, 300, 0.1),  # 48 periods: a 5-minute log
        np.r_[np.linspace(0, 10, 100), np.linspace(1010, 1020, 100)],  # a 1000 s pause
    ],
    ids=["long log", "a pause"],
)
def test_motion_faster_than_the_logs_duration_resolves_is_not_smoothed_away(t):
    # in the log's duration / 100 as the unit, scipy's search of the smoothing
    # weight ends at 1e-5 of its interval: the spline was nearly flat, the
    # velocities 0 and the "noise" the whole signal (median error 0.707)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and without a warning: it is found and fixed
        _, velocity, noise = velocities_from_positions(t, sine_log(t), trim=5)
    assert np.median(np.abs(velocity[:, 0] - np.cos(t[5:-5]))) < 0.02  # sigma 0.01
    np.testing.assert_allclose(noise, 0.01, rtol=0.3)


def test_a_spline_that_still_misses_the_motion_is_warned_of(monkeypatch):
    monkeypatch.setattr(_data, "_REFINEMENTS", 0)  # the duration / 100 only, as before
    t = np.arange(0, 300, 0.1)
    with pytest.warns(UserWarning, match="column 0 of Q still misses motion"):
        velocities_from_positions(t, sine_log(t))


def test_a_spline_that_cannot_be_fitted_names_the_stamps_gaps(monkeypatch):
    def ill_posed(x, y, *args, **kwargs):
        raise ValueError("Seems like the problem is ill-posed")  # scipy's message

    monkeypatch.setattr(_data, "make_smoothing_spline", ill_posed)
    t = np.r_[np.arange(0, 10, 0.1), 30.0 + np.arange(0, 10, 0.1)]
    with pytest.raises(ValueError, match=r"column 0 .* gaps range from 0.1 to 20.1 \(t\[99\]"):
        velocities_from_positions(t, sine_log(t))


def test_a_log_whose_gaps_no_spline_can_span_is_refused_with_where_to_split_it():
    # two 30 s sessions at 50 Hz a day apart: scipy's banded factor fails
    session = np.arange(1500) * 0.02
    t = np.r_[session, session + 86400.0]
    with pytest.raises(ValueError, match=r"t\[1499\] = 29.98 to t\[1500\] = 86400.0.*Split"):
        velocities_from_positions(t, sine_log(t))
    for part in (slice(0, 1500), slice(1500, None)):  # as it says: each session alone
        _, velocity, _ = velocities_from_positions(t[part], sine_log(t[part]), trim=5)
        assert np.median(np.abs(velocity[:, 0] - np.cos(t[part][5:-5]))) < 0.02


def test_a_finer_unit_that_cannot_be_fitted_keeps_the_last_units_spline(monkeypatch):
    t = np.arange(0, 300, 0.1)  # needs a finer unit than the duration / 100
    with pytest.warns(UserWarning, match="still misses motion"):
        monkeypatch.setattr(_data, "_REFINEMENTS", 0)
        expected = velocities_from_positions(t, sine_log(t))
    monkeypatch.undo()
    fit = _data.make_smoothing_spline

    def only_the_first_unit(x, y, *args, **kwargs):
        if x[-1] > 100.0 * (1 + 1e-12):
            raise ValueError("Seems like the problem is ill-posed")  # scipy's message
        return fit(x, y, *args, **kwargs)

    monkeypatch.setattr(_data, "make_smoothing_spline", only_the_first_unit)
    with pytest.warns(UserWarning, match="unit of time of 0.01 of the log's duration"):
        result = velocities_from_positions(t, sine_log(t))
    for got, want in zip(result, expected):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("pause", [3e5, 1e7, 1e9])
def test_sessions_apart_in_one_log_are_refused_naming_the_pause(pause):
    """Past a million times the median spacing no spline spans the pause: at 1e7 s
    (1e8 spacings) it was fitted with both sessions' motion smoothed to v = 0, and
    at 1e9 s the 0.1 s stamps were blamed as samples logged twice."""
    session = np.arange(0, 10, 0.1)
    t = np.r_[session, 10 + pause + session]
    Q = np.sin(np.r_[session, session])[:, None]
    with pytest.raises(ValueError, match=r"t pauses for .* from t\[99\] = 9\.9 to t\[100\]"):
        velocities_from_positions(t, Q)
    # each session alone is smoothed as any log
    _, v, _ = velocities_from_positions(session, Q[:100], trim=5)
    assert np.abs(v[:, 0] - np.cos(session[5:-5])).max() < 0.01


def test_a_pause_the_spline_spans_is_smoothed_over():
    session = np.arange(0, 10, 0.1)
    t = np.r_[session, 1e3 + session]  # 1e4 spacings
    Q = np.r_[np.sin(session), np.sin(session)][:, None]
    _, v, _ = velocities_from_positions(t, Q, trim=5)
    inner = np.r_[5:95, 105:190]  # away from the ends and from the pause
    assert np.abs(v[inner - 5, 0] - np.cos(t[inner] - np.where(inner >= 100, 1e3, 0))).max() < 0.01


def test_a_wrapped_heading_not_named_an_angle_is_warned_of():
    # the spline smoothed the 2 pi jumps of a wrapped heading into yaw rates up
    # to 54 rad/s off, silently (probe 21)
    t, q, measured = log(0, (0.0, 0.0, 3.0))
    assert np.any(np.abs(np.diff(measured[:, 2])) > 1.5 * np.pi)  # the log wraps
    with pytest.warns(UserWarning, match=r"column 2 stays within \[-pi, pi\]"):
        velocities_from_positions(t, measured)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        velocities_from_positions(t, measured, angles=[2])
        velocities_from_positions(t, q)  # unwrapped: no jump
