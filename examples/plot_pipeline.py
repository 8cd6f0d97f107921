"""
The estimator in a Pipeline: what a transformer in front does to the constraint
===============================================================================

``NonholonomicGPRegressor`` evaluates ``constraint(X)`` on the X it receives.
In a :class:`~sklearn.pipeline.Pipeline` that is the output of the steps in
front, not the raw configuration. A transformer that changes the columns the
constraint reads therefore changes the constraint: a
:class:`~sklearn.preprocessing.StandardScaler` on all columns rescales the
heading angle phi, and ``A(phi)`` is then evaluated at the wrong angle.

Two correct ways: scale only the columns the constraint does not read (here
the positions, with a :class:`~sklearn.compose.ColumnTransformer`), or write
the constraint in the transformed coordinates.
"""

import matplotlib.pyplot as plt
import numpy as np
from sklearn.compose import ColumnTransformer
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from sknhgp import NonholonomicGPRegressor
from sknhgp.metrics import constraint_violation, field_error
from sknhgp.systems import Unicycle

unicycle = Unicycle()
X, y = unicycle.training_data(random_state=0)
X_test, _ = unicycle.training_data(random_state=1)
kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3)


def nh_gp():
    return NonholonomicGPRegressor(kernel, constraint=unicycle.constraint, normalize_y=True)


positions_only = ColumnTransformer([("scale", StandardScaler(), [0, 1])], remainder="passthrough")
pipelines = {
    "no transformer": nh_gp(),
    "StandardScaler on all columns\n(wrong: rescales phi)": make_pipeline(
        StandardScaler(), nh_gp()
    ),
    "scaler on (x, y) only": make_pipeline(positions_only, nh_gp()),
}

# %%
# The violation is measured with the true A(q) of the raw test configurations.
violations, errors = [], []
for name, model in pipelines.items():
    F = model.fit(X, y).predict(X_test)
    violations.append(constraint_violation(unicycle.constraint(X_test), F).max())
    errors.append(field_error(F, unicycle.true_field(X_test)).mean())
    print(
        f"{name.splitlines()[0]:32s} max |A f| {violations[-1]:.1e}  mean field error {errors[-1]:.4f}"
    )

fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
labels = list(pipelines)
left.barh(labels, np.maximum(violations, 1e-18), color=["C0", "C3", "C2"])
left.set(xscale="log", xlabel="max $\\|A(q) \\hat f(q)\\|$ (true A)", title="Admissibility")
right.barh(labels, errors, color=["C0", "C3", "C2"])
right.set(xlabel="mean field error", title="Accuracy")
right.set_yticks([])
fig.tight_layout()
