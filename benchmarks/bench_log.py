"""What learning from positions costs, and whether a trajectory-consistent likelihood helps.

A commanded unicycle's log (CommandedUnicycle: three 10 s trajectories at
20 Hz under random commands, gains 0.8 and 1.3 and a drift), positions
measured with noise sigma = 0.01 and the heading wrapped. The same NH GP
(control-affine kernel, ambient noise) learns q' = f(q, u) from

* the true velocities at the true states (the ideal);
* smoothing-spline velocities, sknhgp.data.velocities_from_positions
  (every 4th of the smoothed samples, 150 pairs);
* finite differences (q_{k+1} - q_k) / dt at the midpoints, treated as white
  noise (every 4th, 150 pairs): what one gets without a smoother;
* the trajectory-consistent likelihood: *all* the differences, as observations
  of f at the midpoints (the midpoint rule for the integral of f over a step),
  with their exact noise covariance sigma^2 / dt^2 (D D^T (x) I_n): two
  consecutive differences share a measurement. It is the likelihood of the
  positions themselves up to the quadrature, computed naively (dense, from the
  formula) with the kernel that the spline fit learned and the true sigma.

For each, the field error on the test commands (mean ||f_hat - f||) and the
mean planar error of the open-loop rollout under them, 5 seeds, with the
time of each. Run ``python benchmarks/bench_log.py``.
"""

import argparse
import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, rollout
from sknhgp.data import velocities_from_positions
from sknhgp.kernels import ActiveDims, control_affine_kernel
from sknhgp.systems import CommandedUnicycle

# no options: --help says what the script measures (and any other argument is refused)
argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()

robot = CommandedUnicycle()
SIGMA, TRIM, EVERY = 0.01, 5, 4
kernel = control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]), [3, 4])
kernel = kernel + WhiteKernel(1e-3)
t_test, u_test, q_test = robot.test_trajectory()
X_test = np.hstack([q_test, u_test])
f_test = robot.field(X_test)


def projector(X):
    A = robot.constraint(X)
    return np.eye(3) - np.linalg.pinv(A) @ A


def fit(X, y):
    gp = NonholonomicGPRegressor(kernel, constraint=robot.constraint, normalize_y=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "The optimal value found", ConvergenceWarning)
        warnings.filterwarnings("ignore", "The part of y outside D_q", UserWarning)
        return gp.fit(X, y)


class ConsistentPosterior:
    """The NH GP posterior mean from differences with correlated noise (dense, naive)."""

    def __init__(self, gp, X, Y, blocks):
        # the spline fit's kernel and centring, in the units of y
        scale, self.centre = float(np.ravel(gp._y_train_std)[0]), gp._y_train_mean
        self.signal = lambda A, B=None: scale**2 * gp.kernel_.k1(A, B)  # noqa: E731
        self.X = X
        P = projector(X)
        Y = Y - P @ self.centre
        N, n = Y.shape
        K = np.einsum("iab,ij,jcb->iajc", P, self.signal(X), P).reshape(N * n, N * n)
        noise = np.zeros((N * n, N * n))
        offset = 0
        for m in blocks:  # m differences of one trajectory: D D^T = tridiag(-1, 2, -1)
            DDt = 2 * np.eye(m) - np.eye(m, k=1) - np.eye(m, k=-1)
            rows = slice(offset * n, (offset + m) * n)
            noise[rows, rows] = np.kron(DDt, np.eye(n)) * (SIGMA / robot.dt) ** 2
            offset += m
        self.weights = np.linalg.solve(K + noise, Y.ravel())
        self.P = P

    def predict(self, X):
        P = projector(X)
        cross = np.einsum("iab,ij,jcb->iajc", P, self.signal(X, self.X), self.P)
        mean = (cross.reshape(len(X) * 3, -1) @ self.weights).reshape(len(X), 3)
        return mean + P @ self.centre


def measure(field):
    field_error = np.linalg.norm(field(X_test) - f_test, axis=1).mean()
    q = rollout(field, q_test[0], t_test, control=u_test)
    return field_error, np.linalg.norm(q[:, :2] - q_test[:, :2], axis=1).mean()


rows = {}
for seed in range(5):
    rng = np.random.default_rng(seed)
    t, trajectories = robot.logs(random_state=seed)
    pairs = {"true velocities": [], "smoothing spline": [], "finite differences": []}
    midpoints, differences, blocks = [], [], []
    for q, u in trajectories:
        measured = q + SIGMA * rng.standard_normal(q.shape)
        measured[:, 2] = np.angle(np.exp(1j * measured[:, 2]))  # wrapped, as logged
        keep = slice(TRIM, -TRIM, EVERY)
        X_true = np.hstack([q, u])[keep]
        pairs["true velocities"].append((X_true, robot.field(X_true)))
        q_hat, velocity, _ = velocities_from_positions(t, measured, angles=[2], trim=TRIM)
        pairs["smoothing spline"].append(
            (np.hstack([q_hat, u[TRIM:-TRIM]])[::EVERY], velocity[::EVERY])
        )
        unwrapped = measured.copy()
        unwrapped[:, 2] = np.unwrap(measured[:, 2])
        X_mid = np.hstack([(unwrapped[1:] + unwrapped[:-1]) / 2, (u[1:] + u[:-1]) / 2])
        d = np.diff(unwrapped, axis=0) / np.diff(t)[:, None]
        pairs["finite differences"].append((X_mid[keep], d[keep]))
        midpoints.append(X_mid)
        differences.append(d)
        blocks.append(len(d))
    fitted = {}
    for name, parts in pairs.items():
        X, y = (np.vstack(p) for p in zip(*parts))
        start = time.perf_counter()
        fitted[name] = fit(X, y)
        fitted[name].elapsed = time.perf_counter() - start
    start = time.perf_counter()
    consistent = ConsistentPosterior(
        fitted["smoothing spline"], np.vstack(midpoints), np.vstack(differences), blocks
    )
    elapsed = time.perf_counter() - start
    for name, gp in fitted.items():
        rows.setdefault(name, []).append((*measure(gp.predict), gp.elapsed))
    rows.setdefault("trajectory-consistent (all 600 differences)", []).append(
        (*measure(consistent.predict), elapsed)
    )
    print(f"seed {seed} done", flush=True)

print(f"\n{'training pairs from':45s} {'field error':>16s} {'rollout error':>16s} {'time [s]':>9s}")
for name, values in rows.items():
    values = np.array(values)
    mean, spread = values.mean(axis=0), values.std(axis=0)
    print(
        f"{name:45s} {mean[0]:8.4f} ({spread[0]:.4f}) {mean[1]:8.4f} ({spread[1]:.4f}) {mean[2]:9.2f}"
    )

spline = np.array(rows["smoothing spline"])
consistent = np.array(rows["trajectory-consistent (all 600 differences)"])
ratio = consistent[:, :2] / spline[:, :2]
print(
    "\ntrajectory-consistent / smoothing spline, seed by seed: field error "
    + " ".join(f"{r:.2f}" for r in ratio[:, 0])
    + ", rollout error "
    + " ".join(f"{r:.2f}" for r in ratio[:, 1])
)
