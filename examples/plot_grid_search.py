"""
Tuning kernel hyperparameters: marginal likelihood and GridSearchCV
===================================================================

The estimator is a scikit-learn regressor, so its hyperparameters can be
chosen two ways: by maximising the log marginal likelihood (``fit`` does it
with L-BFGS-B and analytic gradients), or by cross-validation with
:class:`~sklearn.model_selection.GridSearchCV`, which reaches the scalar
kernel's parameters through nested names such as
``kernel__k1__k2__kernel__length_scale``.

We learn a unicycle's field and compare the two.
"""

import matplotlib.pyplot as plt
import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV, KFold

from sknhgp import NonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.systems import Unicycle

unicycle = Unicycle()
X, y = unicycle.training_data(random_state=0)

# %%
# A kernel on all three coordinates, plus the ambient noise.
kernel = C(1.0) * ActiveDims(RBF(1.0), [0, 1, 2]) + WhiteKernel(1e-3)
gp = NonholonomicGPRegressor(kernel, constraint=unicycle.constraint, normalize_y=True)
gp.fit(X, y)
print("marginal likelihood optimum:", gp.kernel_)
best_ml = gp.kernel_.k1.k2.kernel.length_scale

# %%
# Cross-validated R^2 over a grid of length scales, everything else fixed
# (``optimizer=None``), in parallel on all cores.
grid = {"kernel__k1__k2__kernel__length_scale": np.geomspace(0.1, 30, 12)}
fixed = NonholonomicGPRegressor(
    kernel.set_params(k2__noise_level=gp.kernel_.k2.noise_level),
    constraint=unicycle.constraint, normalize_y=True, optimizer=None,
)
search = GridSearchCV(fixed, grid, cv=KFold(5, shuffle=True, random_state=0), n_jobs=-1)
search.fit(X, y)
scales = grid["kernel__k1__k2__kernel__length_scale"]
scores = search.cv_results_["mean_test_score"]
print("cross-validation optimum: length_scale =",
      search.best_params_["kernel__k1__k2__kernel__length_scale"])

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.semilogx(scales, scores, "o-", label="5-fold CV $R^2$")
ax.fill_between(scales, scores - search.cv_results_["std_test_score"],
                scores + search.cv_results_["std_test_score"], alpha=0.2)
ax.axvline(best_ml, color="k", ls="--", label="marginal-likelihood optimum")
ax.set(xlabel="length scale", ylabel="$R^2$", ylim=(max(scores.min(), -1), 1.02),
       title="Unicycle: choosing the length scale")
ax.legend()
fig.tight_layout()
