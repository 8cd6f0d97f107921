"""
Constraint discovery: learn A(q) from data, then the structure-preserving GP on it
==================================================================================

Every estimator of the package needs the constraint A(q). For a new vehicle
it may be unknown. :class:`~sknhgp.constraints.ConstraintDiscovery` finds it
from the same data: states q and noisy velocities q' (the paper's protocol,
120 samples, noise sigma = 0.03). Rows a(q) = Xi theta(q) range over a
library of functions of the angles. Each relation the data obey within the
noise is found with as few terms as the data allow, and a coefficient the
data cannot tell from +-1 is fixed there. The number of constraints k and the
rows are chosen by the marginal likelihood of the NH GP, less log N / 2 per
fitted coefficient (BIC). We run it on four systems with constraints (the car
also with a wheelbase of 1.3, whose coefficient stays fitted) and on an
omnidirectional robot, which has none. For every system we print:

* the discovered equations beside the true ones (seed 0);
* how often the true k was found, over the seeds;
* the largest principal angle between the discovered D_q and the true one,
  averaged over the test states;
* the field and rollout (mean planar) errors of four GPs on the test
  trajectory: the standard GP, the NH GP with the discovered and with the
  true constraint, and the adapted-coordinates GP on the discovered basis
  of D_q (``discovery.basis_``).

``python examples/plot_constraint_discovery.py --seeds 10`` (the default)
prints the table; ``--output-dir`` says where the figure of the spectra goes.
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.linalg import null_space, subspace_angles
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import AdaptedCoordinatesGPRegressor, NonholonomicGPRegressor
from sknhgp.constraints import ConstraintDiscovery, TrigonometricLibrary
from sknhgp.metrics import evaluate_on_test_trajectory
from sknhgp.systems import (
    ChaplyginSleigh,
    KinematicCar,
    OmnidirectionalRobot,
    Unicycle,
    VerticalRollingDisk,
)

parser = argparse.ArgumentParser(description="Constraint discovery.")
parser.add_argument("--seeds", type=int, default=10)
parser.add_argument("--output-dir", type=Path, default=Path("figures"))
options = parser.parse_known_args()[0]  # the defaults in a notebook

# the library: cos and sin of the angles (and their products for the car,
# whose front wheel turns by theta + psi)
SYSTEMS = {
    "rolling disk": (VerticalRollingDisk(), TrigonometricLibrary(angles=[2, 3])),
    "unicycle": (Unicycle(), TrigonometricLibrary(angles=[2])),
    "Chaplygin sleigh": (ChaplyginSleigh(), TrigonometricLibrary(angles=[2])),
    "kinematic car": (KinematicCar(), TrigonometricLibrary(angles=[2, 3], degree=2)),
    # a wheelbase that is not 1: its coefficient stays fitted, the rear wheel's are +-1
    "car, L = 1.3": (KinematicCar(length=1.3), TrigonometricLibrary(angles=[2, 3], degree=2)),
    "omnidirectional robot": (OmnidirectionalRobot(), TrigonometricLibrary(angles=[2])),
}


def true_k(system):
    A = system.constraint(np.zeros((1, system.n_coordinates)))
    return int(np.linalg.matrix_rank(A[0]))


def largest_angle(discovered, true, states):
    """Mean over states of the largest principal angle between the two D_q."""
    angles = [
        subspace_angles(null_space(a), null_space(b)).max()
        for a, b in zip(discovered(states), true(states))
    ]
    return float(np.mean(angles))


def gp(system, constraint=None, basis=None):
    kernel = C(1.0) * RBF(np.ones(system.n_coordinates)) + WhiteKernel(1e-2)
    if basis is not None:  # independent GPs on the coordinates nu of f = B nu
        return AdaptedCoordinatesGPRegressor(kernel, basis=basis, normalize_y=True)
    return NonholonomicGPRegressor(kernel, constraint=constraint, normalize_y=True)


# %%
# Discovery and the three GPs, seed by seed
# -----------------------------------------
results, reports, spectra = {}, {}, {}
start = time.perf_counter()
for name, (system, library) in SYSTEMS.items():
    _, test_states = system.test_trajectory()
    rows = []
    for seed in range(options.seeds):
        X, y = system.training_data(random_state=seed)
        discovery = ConstraintDiscovery(library, coordinates=system.coordinates).fit(X, y)
        found = discovery.n_constraints_ == true_k(system)
        angle = largest_angle(discovery, system.constraint, test_states[::10])
        errors = []
        models = [{}, {"constraint": discovery.constraint_}, {"constraint": system.constraint}]
        models.append({"basis": discovery.basis_})  # the adapted GP on the discovered basis
        for model in models:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                model = gp(system, **model).fit(X, y)
            metrics, _ = evaluate_on_test_trajectory(system, model.predict)
            errors += [metrics["mean field error"], metrics["mean planar error"]]
        rows.append([found, angle, *errors])
        if seed == 0:
            reports[name] = discovery.report()
            spectra[name] = (discovery.spectrum_, discovery.noise_floor_)
    results[name] = np.array(rows, dtype=float)
    print(f"{name} done ({time.perf_counter() - start:.0f} s)", flush=True)

# %%
# The equations of seed 0 beside the true constraint
# --------------------------------------------------
for name, (system, _) in SYSTEMS.items():
    A = system.constraint(np.array([[0.3, -0.2, 0.4, 0.1][: system.n_coordinates]]))[0]
    print(f"\n{name}: true A(q) at q = (0.3, -0.2, 0.4, 0.1):\n{np.round(A, 3)}")
    print(reports[name])

# %%
# The table: means over the seeds. "NH" is NonholonomicGPRegressor with the
# discovered or the true constraint; "adapted" is AdaptedCoordinatesGPRegressor
# on the discovered basis.
print(f"\n{'':22s} {'true k':>9s} {'angle':>7s}   {'field error':^35s}   {'rollout error':^35s}")
columns = "standard NH disc. NH true adapted"
print(f"{'system':22s} {'found':>9s} {'[rad]':>7s}   {columns:>35s}   {columns:>35s}")
for name, rows in results.items():
    mean = rows.mean(axis=0)
    field, rollout = mean[2::2], mean[3::2]
    print(
        f"{name:22s} {int(rows[:, 0].sum()):>3d} of {len(rows):<2d} {mean[1]:7.4f}   "
        + " ".join(f"{e:8.4f}" for e in field)
        + "   "
        + " ".join(f"{e:8.4f}" for e in rollout)
    )

# %%
# The spectra: energies of the velocities along candidate rows, in units of
# the noise, for seed 0. Rows under the pure-noise band's edge (dashed) are
# relations the data obey; the constraints are chosen among them.
try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # plotting is an optional extra
    plt = None
if plt is not None:
    fig, axes = plt.subplots(1, len(spectra), figsize=(3.2 * len(spectra), 3.4), sharey=True)
    for ax, (name, (spectrum, edge)) in zip(axes, spectra.items()):
        ax.semilogy(np.arange(1, len(spectrum) + 1), spectrum, "o", ms=3)
        ax.axhline(edge, color="k", ls="--", lw=1)
        ax.set(title=name, xlabel="candidate row")
    axes[0].set(ylabel="energy / noise floor")
    fig.tight_layout()
    options.output_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(options.output_dir / "constraint_discovery.png", dpi=110)
    print(f"saved constraint_discovery.png in {options.output_dir.name}/")
