"""Quick start: learn a unicycle's vector field that never slips sideways.

The unicycle q = (x, y, phi) may only move along its heading:
A(q) = [sin phi, -cos phi, 0]. We learn f from 60 noisy samples with the
nonholonomic GP and with the standard vector GP (``constraint=None``), and
compare their field errors and constraint violations on fresh points.
"""

import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel

from sknhgp import NonholonomicGPRegressor


def no_side_slip(X):
    phi = X[:, 2]
    return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]


def true_field(X):
    speed = 1.0 + 0.3 * np.sin(X[:, 0])
    return np.stack([speed * np.cos(X[:, 2]), speed * np.sin(X[:, 2]), 0.3 * X[:, 1]], axis=1)


rng = np.random.default_rng(0)
X = rng.uniform(-2, 2, size=(60, 3))
y = true_field(X) + 0.05 * rng.normal(size=(60, 3))
X_test = rng.uniform(-2, 2, size=(500, 3))

for name, constraint in [("standard GP", None), ("nonholonomic GP", no_side_slip)]:
    kernel = 1.0 * RBF([1.0] * 3) + WhiteKernel(1e-2)
    gp = NonholonomicGPRegressor(kernel, constraint=constraint, random_state=0).fit(X, y)
    mean = gp.predict(X_test)
    field_error = np.linalg.norm(mean - true_field(X_test), axis=1).mean()
    violation = np.abs(np.einsum("ikj,ij->ik", no_side_slip(X_test), mean)).max()
    print(
        f"{name:16s} mean field error {field_error:.4f}   max |A f| {violation:.2e}"
        f"   noise variance {gp.noise_variance_:.2e} (true 2.5e-03)"
    )
