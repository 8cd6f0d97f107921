"""
Tuning kernel hyperparameters: marginal likelihood and GridSearchCV
===================================================================

The estimator is a scikit-learn regressor, so its hyperparameters can be
chosen two ways: by maximising the log marginal likelihood (``fit`` does it
with L-BFGS-B and analytic gradients), or by cross-validation with
:class:`~sklearn.model_selection.GridSearchCV`, which reaches the scalar
kernel's parameters through nested names such as
``kernel__k1__k2__kernel__length_scale``.

We learn a unicycle's field and compare the two, with the conveniences a GP
user expects: optimiser progress (``verbose``), the fitted hyperparameters in
natural units (``hyperparameters_``), scorers that measure the vector field's
error and its constraint violation (:mod:`sknhgp.metrics`), and the predictive
distribution of new noisy observations (``predict_y``).
"""

import matplotlib.pyplot as plt
import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV, KFold, cross_validate

from sknhgp import NonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import ConstraintViolationScorer, field_error_scorer
from sknhgp.systems import Unicycle

unicycle = Unicycle()
X, y = unicycle.training_data(random_state=0)

# %%
# A kernel on all three coordinates, plus the ambient noise.
kernel = C(1.0) * ActiveDims(RBF(1.0), [0, 1, 2]) + WhiteKernel(1e-3)
gp = NonholonomicGPRegressor(
    kernel,
    constraint=unicycle.constraint,
    normalize_y=True,
    n_restarts_optimizer=2,
    random_state=0,
    verbose=1,
)
print(gp)
gp.fit(X, y)
print("marginal likelihood optimum:", gp.kernel_)
for name, value in gp.hyperparameters_.items():
    print(f"  {name:28s} {np.round(value, 4)}")
best_ml = gp.kernel_.k1.k2.kernel.length_scale

# %%
# The latent field's std (``predict``) and that of a new noisy observation
# (``predict_y``, which adds ``noise_variance_``).
_, latent = gp.predict(X[:3], return_std=True)
_, observed = gp.predict_y(X[:3], return_std=True)
print("latent std:  ", np.round(latent[0], 4))
print("observed std:", np.round(observed[0], 4), f"(noise variance {gp.noise_variance_:.2e})")

# %%
# Cross-validated R^2 over a grid of length scales, everything else fixed
# (``optimizer=None``), in parallel on all cores.
grid = {"kernel__k1__k2__kernel__length_scale": np.geomspace(0.1, 30, 12)}
fixed = NonholonomicGPRegressor(
    kernel.set_params(k2__noise_level=gp.kernel_.k2.noise_level),
    constraint=unicycle.constraint,
    normalize_y=True,
    optimizer=None,
)
scoring = {"R2": "r2", "field error": field_error_scorer}
search = GridSearchCV(
    fixed,
    grid,
    scoring=scoring,
    refit="field error",
    cv=KFold(5, shuffle=True, random_state=0),
    n_jobs=-1,
)
search.fit(X, y)
scales = grid["kernel__k1__k2__kernel__length_scale"]
print(
    "cross-validation optimum of the field error: length_scale =",
    search.best_params_["kernel__k1__k2__kernel__length_scale"],
)

fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
for ax, name in zip(axes, scoring):
    scores = search.cv_results_[f"mean_test_{name}"]
    spread = search.cv_results_[f"std_test_{name}"]
    if name == "field error":  # scorers maximise: the error is the negative score
        scores = -scores
    ax.semilogx(scales, scores, "o-", label=f"5-fold CV {name}")
    ax.fill_between(scales, scores - spread, scores + spread, alpha=0.2)
    ax.axvline(best_ml, color="k", ls="--", label="marginal-likelihood optimum")
    ax.set(xlabel="length scale", ylabel=name, title=f"Unicycle: {name} against length scale")
    ax.legend(fontsize=8)
axes[0].set_ylim(max(search.cv_results_["mean_test_R2"].min(), -1), 1.02)
fig.tight_layout()

# %%
# The constraint violation as a cross-validation score: the NH GP is
# admissible by construction, the standard GP (``constraint=None``) is not.
violation = ConstraintViolationScorer(unicycle.constraint)
for name, constraint in (("standard GP", None), ("NH GP", unicycle.constraint)):
    model = NonholonomicGPRegressor(kernel, constraint=constraint, normalize_y=True)
    result = cross_validate(
        model, X, y, cv=5, scoring={"field error": field_error_scorer, "violation": violation}
    )
    print(
        f"{name:12s} field error {-result['test_field error'].mean():.4f}, "
        f"constraint violation {-result['test_violation'].mean():.2e}"
    )
