"""From a robot's log to training pairs: velocities from sampled, noisy positions.

A log holds time stamps t_k (not necessarily regular) and measured
configurations q_k (motion capture, odometry), with angles wrapped to
(-pi, pi]; velocities are rarely measured. :func:`velocities_from_positions`
unwraps the angles, fits one smoothing spline per coordinate with
:func:`scipy.interpolate.make_smoothing_spline` (the penalised cubic spline
whose smoothing weight is chosen by generalised cross-validation, so no
tuning; irregular time stamps are native to it) and returns the smoothed
configurations and their derivative: the pairs (q, q') a nonholonomic GP is
fitted on.

Why a smoothing spline: a Savitzky-Golay filter (``scipy.signal.savgol_filter``)
needs regular samples and a window chosen by hand, and finite differences
amplify the noise by 1/dt. The spline's errors are not white: they are
correlated along the trajectory and largest in the first and last few
samples, where the spline has data on one side only (``trim`` drops them).
The GP's WhiteKernel then learns an effective noise level. Because the
errors are correlated, the GP explains part of them as signal inside D_q, and
the estimator's off-distribution check may report that the part of y outside
D_q exceeds the learned noise: on a unicycle log with sigma = 0.01 on the
positions (``tests/test_data.py``) by 2.3 times. It says the velocities are
not white-noise observations. The field is still learned (field error 0.0098
there, against 0.00015 from the true velocities).

Logs as robots record them: :func:`read_rosbag` reads the poses and the
commands of a ROS 1 or ROS 2 bag (SQLite or MCAP) as (q, u, t), and
:func:`training_pairs_from_rosbag` turns a bag into training pairs (X, y) in
one call (``pip install sknhgp[ros]``). :func:`command_rates` gives how fast
the commands changed, the input a GP needs to learn the lag of a robot's servos.
"""

import warnings
from typing import Any

import numpy as np
from scipy.interpolate import make_smoothing_spline

from .._core._callables import real_array
from .._core._checks import columns as checked_columns
from .._core._typing import Array, ArrayLike
from ._rosbag import read_rosbag

__all__ = [
    "velocities_from_positions",
    "command_rates",
    "read_rosbag",
    "training_pairs_from_rosbag",
]

# The log's duration in the unit of time the spline is fitted in (measured: on
# 200 samples of sines of 1 to 16 periods and noise 0.001 to 0.1, a duration
# of 10 misses the fastest, 1000 smooths the slowest too little).
_SPAN = 100.0
# scipy searches the smoothing weight on a linear scale to an absolute 1e-5
# (units time^3): motion faster than the unit resolves (a long log, a log with
# a pause) wants a weight below that, and the spline misses it, its residual
# then the motion itself, correlated from sample to sample (lag-1
# autocorrelation 0.99 on a 300 s log of a 1 rad/s sine; -0.4 to 0 where the
# spline is right). Such a coordinate is fitted again in a 10 times finer
# unit, whose weight is 1000 times larger, up to this many times.
_REFINEMENTS = 5
_CORRELATED = 0.5
# A gap longer than this many times the median spacing is a pause between
# sessions: at 3e6 the spline is ill-posed, at 1e8 it is fitted with the
# motion on both sides smoothed away (10 s at 10 Hz on either side of it).
_PAUSE = 1e6
# Stamps closer than this fraction of the duration are one sample logged twice
# to the spline (whose weights go as 1 / gap^3): its velocities break near 1e-12.
_MIN_GAP = 1e-9


def _check_stamps(
    times, breaks="breaks the smoothing spline. Merge such samples (average their Q)"
):
    """Strictly increasing stamps, none a repeat of its predecessor to rounding
    (which ``breaks`` what the caller computes: said in the message)."""
    gaps = np.diff(times)
    if np.any(gaps <= 0):
        raise ValueError("t must be strictly increasing (sort the log, drop repeated stamps)")
    close = np.flatnonzero(gaps < _MIN_GAP * (times[-1] - times[0]))
    if close.size:
        k = close[0]
        raise ValueError(
            f"t has {close.size} stamp(s) closer to the previous one than {_MIN_GAP:g} of the "
            f"log's duration (t[{k}] = {float(times[k])!r}, t[{k + 1}] = {float(times[k + 1])!r}): a sample "
            f"logged twice, to rounding, which {breaks} or drop the repeats."
        )


def _check_pauses(times):
    """No gap a spline cannot span: past ``_PAUSE`` times the median spacing its
    fit fails, or worse, smooths the motion on both sides away (velocities near
    0, only the too-smooth warning to tell)."""
    gaps = np.diff(times)
    k = int(np.argmax(gaps))
    typical = float(np.median(gaps))
    if typical > 0 and gaps[k] > _PAUSE * typical:
        raise ValueError(
            f"t pauses for {float(gaps[k]):.3g} from t[{k}] = {float(times[k])!r} to "
            f"t[{k + 1}] = {float(times[k + 1])!r}, {gaps[k] / typical:.2g} times the median "
            f"spacing of its stamps (more than {_PAUSE:g}): no smoothing spline spans such a "
            "pause. Split the log there and smooth each session alone."
        )


def velocities_from_positions(
    t: ArrayLike, Q: ArrayLike, *, angles: Any = (), trim: int = 0
) -> tuple[Array, Array, Array]:
    """Smoothed configurations, velocities and the position noise of one log.

    Parameters
    ----------
    t : array-like of shape (n_times,)
        Strictly increasing time stamps, at least 5, not necessarily regular,
        in any unit (the velocities are per that unit). Two stamps closer
        than 1e-9 of the log's duration are one sample logged twice and are
        refused: merge them first.
    Q : array-like of shape (n_times, n)
        Measured configurations, in any unit (each coordinate is smoothed in
        its own scale, so the result does not depend on it).
    angles : sequence of int, default=()
        Columns of Q that are angles, wrapped (to (-pi, pi] or any interval
        of length 2 pi); they are unwrapped before smoothing and returned
        unwrapped (continuous).
    trim : int, default=0
        Samples dropped at each end, where the spline's derivative is least
        accurate.

    Returns
    -------
    q : ndarray of shape (n_times - 2 trim, n)
        The smoothed configurations.
    velocity : ndarray of shape (n_times - 2 trim, n)
        Their time derivative.
    noise : ndarray of shape (n,)
        The RMS residual Q - q of each coordinate over the whole log: an
        estimate of the position noise (slightly low, since the spline fits
        part of it).

    Notes
    -----
    scipy chooses the smoothing weight by generalised cross-validation in a
    fixed interval, so the spline is fitted in a unit of time in which the log
    lasts 100. Motion faster than that unit resolves (a log of many minutes,
    or one with a long pause) would be smoothed away; its sign is a residual
    Q - q correlated from one sample to the next, and such a coordinate is
    fitted again in a unit 10 times finer (up to 1e5 times), with a
    UserWarning if none resolves it. Sessions hours apart in one log (a gap
    over a million times the median spacing of the stamps) no spline can span:
    a ValueError names the gap; smooth each session alone.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.data import velocities_from_positions
    >>> rng = np.random.default_rng(0)
    >>> t = np.sort(rng.uniform(0, 10, 200))  # irregular time stamps
    >>> heading = np.angle(np.exp(1j * 0.8 * t))  # wrapped to (-pi, pi]
    >>> Q = np.c_[np.sin(t), heading] + 0.01 * rng.normal(size=(200, 2))
    >>> q, v, noise = velocities_from_positions(t, Q, angles=[1], trim=5)
    >>> bool(np.abs(v[:, 1] - 0.8).max() < 0.05), bool(np.abs(v[:, 0] - np.cos(t[5:-5])).max() < 0.1)
    (True, True)
    >>> bool(0.005 < noise[1] < 0.015)
    True
    """
    times = np.asarray(real_array(t, "t must be", ValueError))
    values = np.array(real_array(Q, "Q must be", ValueError), dtype=float)
    if times.ndim != 1 or times.size < 5:
        raise ValueError(f"t must be 1-D with at least 5 time stamps; got shape {times.shape}")
    if values.ndim != 2 or values.shape[0] != times.size:
        raise ValueError(
            f"Q must have shape (n_times, n) = ({times.size}, n); got shape {values.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(values))):
        raise ValueError("t and Q must be finite; drop or interpolate the missing samples first")
    if np.all(np.diff(times) > 0):  # else _check_stamps says so first
        _check_pauses(times)
    _check_stamps(times)
    if (
        isinstance(trim, bool)
        or not isinstance(trim, (int, np.integer))
        or not (0 <= trim and 2 * trim < times.size - 1)
    ):
        raise ValueError(f"trim must be an integer in [0, {(times.size - 2) // 2}]; got {trim!r}")
    columns = checked_columns(angles, "angles", values.shape[1], of="Q")
    _warn_of_wrapped_angles(values, columns)
    values[:, columns] = np.unwrap(values[:, columns], axis=0)
    # and each coordinate in its own unit: the spline's search and sums
    # neither overflow at positions of 1e200 nor lose the residual at 1e-200
    centre = values.mean(axis=0)
    spread = np.abs(values - centre).max(axis=0)
    spread[spread == 0] = 1.0  # a constant coordinate: its spline is the constant
    smoothed, velocity, noise = np.empty_like(values), np.empty_like(values), np.empty(len(centre))
    for j in range(values.shape[1]):
        measured = (values[:, j] - centre[j]) / spread[j]
        fitted, rate = _smoothed(times, measured, j)
        smoothed[:, j] = centre[j] + spread[j] * fitted
        velocity[:, j] = spread[j] * rate
        noise[j] = spread[j] * np.sqrt(np.mean((measured - fitted) ** 2))
    kept = slice(trim, times.size - trim)
    return smoothed[kept], velocity[kept], noise


def _warn_of_wrapped_angles(values, angles):
    """Warn of a column not in ``angles`` that looks like a wrapped angle: within
    [-pi, pi] and jumping by more than 1.5 pi between two samples (the spline
    would smooth the jump into a rate of tens of rad/s)."""
    others = np.setdiff1d(np.arange(values.shape[1]), angles)
    inside = np.all(np.abs(values[:, others]) <= np.pi + 1e-9, axis=0)
    jumps = np.any(np.abs(np.diff(values[:, others], axis=0)) > 1.5 * np.pi, axis=0)
    for j in others[inside & jumps]:
        warnings.warn(
            f"Q's column {j} stays within [-pi, pi] and jumps by more than 1.5 pi between "
            f"two samples: if it is a wrapped angle, give angles=[..., {j}] (it is smoothed "
            "as a coordinate, and its jump as a rate)",
            UserWarning,
            stacklevel=3,
        )


def _smoothed(times, measured, column):
    """The smoothing spline's values and derivative (per unit of ``times``) at
    ``times``, fitted in a unit of time in which the log lasts ``_SPAN`` or, if
    its residual shows that the spline missed the motion, a finer one."""
    # scipy searches the smoothing weight (units time^3) in a fixed interval:
    # in a fixed unit of time the search, and the velocities, do not depend on
    # whether t is in seconds or minutes
    best = None  # (spline, unit, values at the stamps) of the finest unit fitted
    for refinement in range(_REFINEMENTS + 1):
        unit = (times[-1] - times[0]) / (_SPAN * 10.0**refinement)
        scaled = (times - times[0]) / unit
        try:
            spline = make_smoothing_spline(scaled, measured)
        except ValueError as exc:  # scipy's "ill-posed": its banded factor failed
            if best is None:
                raise ValueError(_ill_posed(times, column)) from exc
            break  # a finer unit cannot be fitted: keep the last one's spline
        best = spline, unit, spline(scaled)
        missed = _lag_correlation(measured - best[2])
        if missed <= _CORRELATED:
            break
    spline, unit, fitted = best
    if missed > _CORRELATED:
        warnings.warn(
            f"the smoothed column {column} of Q still misses motion (its residual is "
            f"correlated from sample to sample, {missed:.2f}) in a unit of time of "
            f"{unit / (times[-1] - times[0]):g} of the log's duration, the finest it could "
            "be fitted in: its velocities may be too smooth. Split the log at its pauses, "
            "or check Q for jumps.",
            UserWarning,
            stacklevel=3,
        )
    return fitted, spline.derivative()((times - times[0]) / unit) / unit


def _ill_posed(times, column):
    """Why the spline of column ``column`` could not be fitted: the stamps' gaps."""
    gaps = np.diff(times)
    k = int(np.argmax(gaps))
    return (
        f"the smoothing spline of column {column} of Q cannot be fitted: its time stamps' "
        f"gaps range from {gaps.min():.3g} to {gaps[k]:.3g} (t[{k}] = {float(times[k])!r} to "
        f"t[{k + 1}] = {float(times[k + 1])!r}), {gaps[k] / gaps.min():.2g} times the closest "
        "stamps. Split the log at its long pauses and smooth each part."
    )


def _lag_correlation(residual):
    """The lag-1 autocorrelation of ``residual`` along the samples (0 if it is 0)."""
    centred = residual - residual.mean()
    energy = centred @ centred
    return float(centred[1:] @ centred[:-1] / energy) if energy > 0 else 0.0


def command_rates(t: ArrayLike, u: ArrayLike) -> Array:
    """How fast the commands changed: (u_k - u_{k-1}) / (t_k - t_{k-1}) at every sample.

    A robot lags its commands (its servos, and its chassis on the contact),
    so its velocity at t_k depends on how the command changed, not on u_k
    alone. These rates, as input columns beside [q, u], let a GP learn the
    lag (the user guide's "Learning a real robot on top of its kinematic
    model" has a kernel linear in them). Give one log at a time: at the join
    of two logs the difference spans both (a log that restarts its clock is
    refused, one whose stamps go on is not). With
    commands held between samples (zero-order hold, as :func:`read_rosbag`
    gives them) a rate is the command's jump over the sample interval, which
    need not be regular. The first sample's rate is 0: the command before the
    log is not known, and is taken as held.

    Parameters
    ----------
    t : array-like of shape (n_times,)
        Strictly increasing time stamps, in any unit (the rates are per that
        unit); two closer than 1e-9 of the log's duration are refused, as in
        :func:`velocities_from_positions`.
    u : array-like of shape (n_times, p) or (n_times,)
        The commands at those times.

    Returns
    -------
    rates : ndarray of the shape of u

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.data import command_rates
    >>> t = np.array([0.0, 0.1, 0.3, 0.4])
    >>> u = np.array([[1.0, 0.0], [1.0, 0.0], [2.0, 0.5], [2.0, 0.5]])
    >>> command_rates(t, u)
    array([[0. , 0. ],
           [0. , 0. ],
           [5. , 2.5],
           [0. , 0. ]])
    """
    times = np.asarray(real_array(t, "t must be", ValueError))
    commands = np.asarray(real_array(u, "u must be", ValueError))
    if times.ndim != 1 or times.size < 1:
        raise ValueError(f"t must be 1-D with at least one time stamp; got shape {times.shape}")
    if commands.ndim not in (1, 2) or commands.shape[0] != times.size:
        raise ValueError(
            f"u must have shape (n_times,) or (n_times, p) with n_times = {times.size}; "
            f"got shape {commands.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(commands))):
        raise ValueError("t and u must be finite; drop or interpolate the missing samples first")
    if times.size > 1:
        _check_stamps(times, "would be a rate of a jump over no time. Merge such samples")
    rates = np.zeros(commands.shape)
    gaps = np.diff(times).reshape((-1,) + (1,) * (commands.ndim - 1))
    with np.errstate(over="ignore"):
        rates[1:] = np.diff(commands, axis=0) / gaps
    if not np.all(np.isfinite(rates)):
        k = int(np.flatnonzero(~np.all(np.isfinite(rates.reshape(len(rates), -1)), axis=1))[0])
        raise ValueError(
            f"the command's rate at t[{k}] = {float(times[k])!r} overflows float64 (its change over "
            f"{float(times[k] - times[k - 1])!r}): rescale t or u"
        )
    return rates


def training_pairs_from_rosbag(
    path: Any,
    pose_topic: str | None = None,
    command_topic: str | None = None,
    *,
    stamps: str = "header",
    command_fields: Any = ("linear.x", "angular.z"),
    trim: int = 0,
    rates: bool = False,
) -> tuple[Array, Array]:
    """The training pairs X = [q, u], y = q' of a robot's ROS bag, in one call.

    :func:`read_rosbag` reads the poses q = (x, y, heading) and the commands u
    held at the pose times; :func:`velocities_from_positions` smooths the
    poses and differentiates them. Fit a model of q' = f(q, u) on the result,
    such as :class:`~sknhgp.NonholonomicGPRegressor` with
    :func:`~sknhgp.kernels.control_affine_kernel`.

    Parameters
    ----------
    path, pose_topic, command_topic, stamps, command_fields
        The bag and what to read from it, as in :func:`read_rosbag`.
    trim : int, default=0
        Samples dropped at each end of the log, as in
        :func:`velocities_from_positions`.
    rates : bool, default=False
        Also the :func:`command_rates` (over the whole log, then trimmed):
        X = [x, y, heading, u, u'], for a model of the servos' lag.

    Returns
    -------
    X : ndarray of shape (n_times - 2 trim, 3 + len(command_fields)), or (..., 3 + 2 len(command_fields))
        The smoothed poses and the command applied there, [x, y, heading, u]
        (and its rate, with ``rates``).
    y : ndarray of shape (n_times - 2 trim, 3)
        The velocities (x', y', heading').

    See Also
    --------
    read_rosbag : the poses, commands and times (q, u, t) of a bag.

    Examples
    --------
    A ROS 2 bag (SQLite storage) of a robot driving along x at 0.5 m/s,
    written with ``rosbags``; the gallery's "From a ROS bag to a model"
    learns a simulated robot from its bags.

    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> from rosbags.rosbag2 import Writer
    >>> from rosbags.typesys import Stores, get_typestore
    >>> from sknhgp.data import training_pairs_from_rosbag
    >>> store = get_typestore(Stores.ROS2_HUMBLE)
    >>> T = store.types
    >>> def driving(ns):
    ...     stamp = T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9)
    ...     position = T["geometry_msgs/msg/Point"](0.5 * ns / 1e9, 0.0, 0.0)
    ...     heading = T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0)
    ...     where = T["geometry_msgs/msg/Pose"](position, heading)
    ...     return T["geometry_msgs/msg/PoseStamped"](T["std_msgs/msg/Header"](stamp, "map"), where)
    >>> vector = T["geometry_msgs/msg/Vector3"]
    >>> forward = T["geometry_msgs/msg/Twist"](vector(0.5, 0.0, 0.0), vector(0.0, 0.0, 0.0))
    >>> bag = Path(tempfile.mkdtemp()) / "straight"
    >>> with Writer(bag, version=9) as writer:
    ...     pose = writer.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
    ...     cmd = writer.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=store)
    ...     writer.write(cmd, 0, store.serialize_cdr(forward, cmd.msgtype))
    ...     for ns in range(0, 2 * 10**9, 10**8):  # poses at 10 Hz for 2 s
    ...         writer.write(pose, ns, store.serialize_cdr(driving(ns), pose.msgtype))
    >>> X, y = training_pairs_from_rosbag(bag, trim=2)
    >>> X.shape, y.shape  # X = [x, y, heading, v, w], y = (x', y', heading')
    ((16, 5), (16, 3))
    >>> bool(np.allclose(y, [0.5, 0.0, 0.0])), bool(np.all(X[:, 3:] == [0.5, 0.0]))
    (True, True)
    """
    q, u, t = read_rosbag(
        path, pose_topic, command_topic, stamps=stamps, command_fields=command_fields
    )
    if len(t) < 5:
        raise ValueError(
            f"the bag has {len(t)} poses from the first command on; velocities need at least 5"
        )
    smoothed, velocity, _ = velocities_from_positions(t, q, angles=[2], trim=trim)
    inputs = np.hstack([u, command_rates(t, u)]) if rates else u
    return np.hstack([smoothed, inputs[trim : len(u) - trim]]), velocity
