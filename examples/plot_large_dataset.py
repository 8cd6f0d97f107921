"""
A long robot log: the sparse nonholonomic GP on 20 000 samples
==============================================================

The exact estimator factors an (N m) x (N m) matrix: at N = 20 000 samples of
the rolling disk that is a 40 000 x 40 000 Cholesky, 13 GB of memory. The
sparse estimator summarises the data through M_u inducing inputs in
configuration space and costs O(N n^2 M_u^2): linear in N. Its predictions are
projected at the query points, so they are exactly admissible however coarse
the approximation.

We fit it with growing numbers of inducing points and compare the field error
with the exact GP on a 2 000-sample subset, with the same hyperparameters.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import constraint_violation, field_error
from sknhgp.systems import VerticalRollingDisk

disk = VerticalRollingDisk()
rng = np.random.default_rng(0)


def log(N):
    """N noisy samples of the disk's field over the angles its trajectories visit."""
    X = np.column_stack(
        [rng.uniform(-5, 5, (N, 2)), rng.uniform(-1, 9, (N, 1)), rng.uniform(0, 25, (N, 1))]
    )
    return X, disk.true_field(X) + 0.03 * rng.normal(size=(N, 4))


X, y = log(20_000)
X_test, _ = log(2_000)
F_test, A_test = disk.true_field(X_test), disk.constraint(X_test)

# %%
# Hyperparameters from the exact GP on a 500-sample subset, then fixed for the
# comparison. (A sparse fit with too few inducing points can prefer a degenerate
# optimum, a nearly constant field with more noise: the trace term of the bound
# penalises length scales its inducing points cannot resolve.)
kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [2, 3]) + WhiteKernel(1e-2)
start = time.perf_counter()
tuned = NonholonomicGPRegressor(kernel, constraint=disk.constraint).fit(X[:500], y[:500])
print(f"tuned in {time.perf_counter() - start:.1f} s: {tuned.kernel_}")
fixed = dict(constraint=disk.constraint, optimizer=None)

exact = NonholonomicGPRegressor(tuned.kernel_, **fixed).fit(X[:2000], y[:2000])
exact_error = field_error(exact.predict(X_test), F_test).mean()
print(f"exact GP on 2 000 samples: mean field error {exact_error:.4f}")

sizes, errors, times = [16, 32, 64, 128, 256], [], []
for n_inducing in sizes:
    start = time.perf_counter()
    gp = SparseNonholonomicGPRegressor(
        tuned.kernel_, n_inducing=n_inducing, random_state=0, **fixed
    ).fit(X, y)
    times.append(time.perf_counter() - start)
    mean = gp.predict(X_test)
    errors.append(field_error(mean, F_test).mean())
    print(
        f"sparse, M_u = {n_inducing:3d}: fit {times[-1]:5.1f} s, mean field error "
        f"{errors[-1]:.4f}, max |A f| {constraint_violation(A_test, mean).max():.1e}"
    )

fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
left.semilogx(sizes, errors, "o-", base=2, label="sparse, N = 20 000")
left.axhline(exact_error, color="k", ls="--", label="exact, N = 2 000")
left.set(xlabel="inducing points $M_u$", ylabel="mean field error", title="Accuracy")
left.legend()
right.loglog(sizes, times, "o-", base=2)
right.set(
    xlabel="inducing points $M_u$", ylabel="fit time, s", title="Cost (fixed hyperparameters)"
)
fig.tight_layout()
