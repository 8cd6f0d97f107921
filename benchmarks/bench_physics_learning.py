"""Learning the MuJoCo systems on top of their kinematic model: field and rollout error.

For each physics system and seed: three training trajectories (the system's
``initial_conditions``), every ``stride``-th sample kept (about the system's
``n_train`` samples in all) with velocity noise 0.03, X = [q] for the disk and
[q, u, u(t - dt)] for the robot (``previous_command=True``). Every variant is
fitted on the same data and evaluated on the test trajectory: the mean field
error |f_hat - q'| along it and the mean planar error of the rollout (25 s for
the disk, 10 s for the robot under the test commands).

Variants: the kinematic prior alone (``nominal_field``); the standard GP and
the NH GP alone (``normalize_y=True``, three restarts of the optimiser for the disk) and
on the prior (``prior_mean=nominal_field``, ``normalize_y=False``), with each
signal kernel of :meth:`Disk.kernels` / :meth:`Robot.kernels`; and the recommended
configuration: the NH GP on the prior whose kernel is chosen by
``GridSearchCV`` with :class:`sknhgp.metrics.RolloutErrorScorer` over the
training trajectories (``GroupKFold``, one trajectory held out per fold), the
candidates including a kernel of zero signal variance, the prior alone.
For the disk also the standard and the NH GP alone with the recommended
output covariance, ``"pooled"``, and the NH GP alone with ``"shared"`` or
``"pooled"`` chosen by the same rollout CV.

For the robot also the GPs of the robot's frame on the prior, linear in its
``actuator_features`` (the command rates, for the servos' lag, and the
commanded v w, for the load of turning): the NH GP in adapted coordinates
(``basis``, drive and turn) and, as its standard counterpart, the same GP with
the full frame R(phi) as basis (drive, side and turn: no constraint); and the
recommended configuration for the robot, that NH GP or the prior alone,
chosen by rollout CV as above.

Every model also rolls out on five more test trajectories (other starts, and
for the robot other commands): one trajectory says little about a rollout.
The table gives the mean error over them ("on 5 more"), and for how many seeds
it is no worse than the prior's.

Run ``python benchmarks/bench_physics_learning.py [n_seeds] [disk|robot|both]``
(needs ``pip install sknhgp[physics]``; 20 s to 2 min a seed on a shared
2-core machine). The table is printed again after every seed.
"""

import argparse
import sys
import time
from collections import Counter

import numpy as np
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, DotProduct, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV, GroupKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer
from sklearn.utils import check_random_state

from sknhgp import AdaptedCoordinatesGPRegressor, NonholonomicGPRegressor, rollout
from sknhgp.kernels import ActiveDims, circle_kernel, control_affine_kernel, torus_kernel
from sknhgp.metrics import RolloutErrorScorer
from sknhgp.systems import PhysicsDifferentialDrive, PhysicsRollingDisk

NOISE = 0.03
# the five more test trajectories start here: the disk's (x, y, phi, theta), the robot's (x, y, phi)
DISK_STARTS = [
    (0, 0, 1.5, 0.3),
    (0, 0, -1.2, -0.2),
    (0, 0, 2.5, 0.6),
    (0, 0, -2.2, 0.0),
    (0, 0, 0.0, -0.7),
]
ROBOT_STARTS = [(0, 0, 0.3), (1, -1, 2.0), (-2, 1, -1.0), (0.5, 0.5, 3.0), (2, 2, -2.5)]


def zero_signal():
    """The prior alone as a kernel: no signal, only the noise."""
    return C(0.0, "fixed") * RBF(1.0, "fixed") + WhiteKernel(1e-3)


def body_frame(X):
    """R(phi), (n, 3, 3): drive, side and turn, a basis of all of R^3. As an
    adapted basis it gives the standard GP in the robot's frame (no constraint)."""
    phi = np.asarray(X)[:, 2]
    R = np.zeros((len(phi), 3, 3))
    R[:, 0, 0] = R[:, 1, 1] = np.cos(phi)
    R[:, 1, 0], R[:, 0, 1], R[:, 2, 2] = np.sin(phi), -np.sin(phi), 1.0
    return R


class Disk:
    name = "rolling disk (25 s)"
    system = PhysicsRollingDisk()
    stride = 5  # 41 samples a trajectory, 123 in all
    n_states = 4
    # alone, the standard GP's fit from the initial kernel stops in a noise-only optimum
    restarts = 3

    def logs(self, seed):
        """[(X, velocity)] of the training trajectories, at every sample."""
        runs = [self.system.simulate(s, self.system.train_horizon) for s in self._starts()]
        return [(q, velocity) for _, q, velocity in runs]

    def extra(self, X, y, groups):
        """The GPs alone with the recommended output covariance, ``"pooled"``, and the
        NH GP alone with ``"shared"`` or ``"pooled"``, whichever held-out rollouts prefer."""
        (name, kernel), system = next(iter(self.kernels().items())), self.system
        alone = {"normalize_y": True, "n_restarts_optimizer": self.restarts, "random_state": 0}
        pooled = {"output_covariance": "pooled", **alone}
        nh = NonholonomicGPRegressor(kernel + WhiteKernel(1e-3), constraint=system.constraint)
        search = GridSearchCV(
            nh.set_params(**alone),
            {"output_covariance": ["shared", "pooled"]},
            scoring=RolloutErrorScorer(dt=self.stride * system.dt, n_states=self.n_states),
            cv=GroupKFold(n_splits=3),
        )
        return {
            f"standard GP, pooled, {name}": clone(nh).set_params(constraint=None, **pooled),
            f"NH GP, pooled, {name}": clone(nh).set_params(**pooled),
            "NH GP, shared or pooled by rollout CV": search,
        }

    def candidates(self, model):
        """The names of a search's candidates."""
        if "output_covariance" in model.param_grid:
            return model.param_grid["output_covariance"]
        return ["zero signal (prior alone)", *self.kernels()]

    def more_tests(self):
        """Five more test trajectories from starts that no training trajectory
        has (the test trajectory continues the first training one: the paper's
        protocol)."""
        tests = []
        for start in DISK_STARTS:
            t, q, velocity = self.system.simulate(start, self.system.test_horizon)
            tests.append((t, q, q, velocity, None))
        return tests

    def _starts(self):
        return np.atleast_2d(np.asarray(self.system.initial_conditions, dtype=float))

    def test(self):
        t, q, velocity = self.system.simulate(
            self.system.test_initial_condition, self.system.test_horizon
        )
        return t, q, q, velocity, None

    def kernels(self):
        """Signal kernels: the torus kernel on the angles (the disk is translation invariant)."""
        return {"torus(phi, theta)": C(1.0, (1e-8, 1e3)) * torus_kernel([2, 3])}


class Robot(Disk):
    name = "differential drive (10 s)"
    system = PhysicsDifferentialDrive(previous_command=True)
    stride = 4  # 51 samples a trajectory, 153 in all
    n_states = 3
    restarts = 0  # seed 0 gives the same numbers with 3 restarts, at 2.5 times the cost

    def logs(self, seed):
        rng = check_random_state(seed)  # as the system's logs: one stream for all starts
        runs = [self.system.simulate(s, self.system.train_horizon, rng) for s in self._starts()]
        return [(np.hstack([q, u]), velocity) for _, u, q, velocity in runs]

    def test(self):
        t, u, q, velocity = self.system.simulate(
            self.system.test_initial_condition, self.system.test_horizon, 12345
        )
        return t, np.hstack([q, u]), q, velocity, u

    def extra(self, X, y, groups):
        """The GPs of the robot's frame on the prior, linear in the actuator features
        (``actuator_features``: the command rates and v w), and the recommended one:
        the NH GP (adapted coordinates), or the prior alone if held-out rollouts say so."""
        system = self.system

        def frame_gp(basis, kernel):
            return make_pipeline(
                FunctionTransformer(system.actuator_features),
                AdaptedCoordinatesGPRegressor(kernel, basis=basis, prior_mean=system.nominal_field),
            )

        def linear(columns):
            return C(1e-2, (1e-8, 1e3)) * ActiveDims(DotProduct(0.0, "fixed"), columns)

        actuator = linear([7, 8]) + linear([9]) + WhiteKernel(1e-3)
        search = GridSearchCV(
            frame_gp(system.basis, actuator),
            {"adaptedcoordinatesgpregressor__kernel": [zero_signal(), actuator]},
            scoring=RolloutErrorScorer(dt=self.stride * system.dt, n_states=self.n_states),
            cv=GroupKFold(n_splits=3),
        )
        return {
            "standard GP (robot's frame) on prior, actuator features": frame_gp(
                body_frame, actuator
            ),
            "NH GP (adapted) on prior, actuator features": frame_gp(system.basis, actuator),
            "recommended: the same, or the prior alone by rollout CV": search,
        }

    def more_tests(self):
        """Five more test trajectories, other starts and commands (seeds 1000 to
        1004): one test trajectory says little about a rollout (the prior's error
        on these is 0.03 to 0.18)."""
        tests = []
        for k, start in enumerate(ROBOT_STARTS):
            t, u, q, velocity = self.system.simulate(start, self.system.test_horizon, 1000 + k)
            tests.append((t, np.hstack([q, u]), q, velocity, u))
        return tests

    def candidates(self, model):
        """The names of a search's candidate kernels."""
        if "adaptedcoordinatesgpregressor__kernel" in model.param_grid:
            return ["zero signal (prior alone)", "actuator features"]
        return super().candidates(model)

    def kernels(self):
        """Signal kernels on phi and the commands (the robot is translation invariant)."""
        phi = C(1.0, (1e-8, 1e3)) * circle_kernel(2)
        return {
            "control-affine(phi; u)": control_affine_kernel(phi, [3, 4]),
            # the servos lag: q' reads how the command changes, u(t) - u(t - dt)
            "control-affine(phi; u, u_prev)": control_affine_kernel(phi, [3, 4, 5, 6]),
        }


def data(case, seed):
    """Thinned noisy training data and the trajectory id of every row."""
    rng = check_random_state(seed)
    X, y, groups = [], [], []
    for i, (log, velocity) in enumerate(case.logs(seed)):
        rows = slice(None, None, case.stride)
        X.append(log[rows])
        y.append(velocity[rows] + NOISE * rng.standard_normal(velocity[rows].shape))
        groups.append(np.full(len(X[-1]), i))
    return np.concatenate(X), np.concatenate(y), np.concatenate(groups)


def variants(case, X, y, groups):
    """name -> fitted model (anything with predict)."""
    system = case.system
    nh = {"constraint": system.constraint}
    prior = {"prior_mean": system.nominal_field}
    kernels = {name: kernel + WhiteKernel(1e-3) for name, kernel in case.kernels().items()}
    first, kernel = next(iter(kernels.items()))
    alone = {"normalize_y": True, "n_restarts_optimizer": case.restarts, "random_state": 0}
    models = {
        f"standard GP, {first}": NonholonomicGPRegressor(kernel, **alone),
        f"NH GP, {first}": NonholonomicGPRegressor(kernel, **alone, **nh),
    }
    for name, kernel in kernels.items():
        models[f"standard GP on prior, {name}"] = NonholonomicGPRegressor(kernel, **prior)
        models[f"NH GP on prior, {name}"] = NonholonomicGPRegressor(kernel, **nh, **prior)
    fitted = {"prior alone": Prior(system.nominal_field)}
    fitted.update({label: model.fit(X, y) for label, model in models.items()})
    search = select(case, X, y, groups)
    fitted["NH GP on prior, kernel by rollout CV"] = search
    fitted["strict: as above, the prior unless better in every fold"] = strict(search, X, y)
    for label, model in case.extra(X, y, groups).items():
        searches = isinstance(model, GridSearchCV)
        fitted[label] = model.fit(X, y, groups=groups) if searches else model.fit(X, y)
    return fitted


def strict(search, X, y):
    """The search's best candidate if it rolls out better than the prior alone (candidate
    0) on every held-out trajectory, else the prior alone: refitted on all the data."""
    results, best = search.cv_results_, search.best_index_
    folds = [results[f"split{i}_test_score"] for i in range(search.n_splits_)]
    better = all(fold[best] > fold[0] for fold in folds)
    model = clone(search.estimator).set_params(**results["params"][best if better else 0])
    model.best_index_, model.search = best if better else 0, search  # for chosen()
    return model.fit(X, y)


def select(case, X, y, groups):
    """The NH GP on the prior, its kernel chosen on held-out trajectories."""
    candidates = [zero_signal()] + [k + WhiteKernel(1e-3) for k in case.kernels().values()]
    system = case.system
    search = GridSearchCV(
        NonholonomicGPRegressor(constraint=system.constraint, prior_mean=system.nominal_field),
        {"kernel": candidates},
        scoring=RolloutErrorScorer(dt=case.stride * system.dt, n_states=case.n_states),
        cv=GroupKFold(n_splits=3),
    )
    return search.fit(X, y, groups=groups)


class Prior:
    def __init__(self, field):
        self.field = field

    def predict(self, X):
        return self.field(X)


def chosen(case, model):
    """Which candidate the search chose."""
    if not hasattr(model, "best_index_"):
        return None
    search = getattr(model, "search", model)  # strict() keeps its search
    return case.candidates(search)[model.best_index_]


def rollout_error(model, test):
    """The mean planar distance of the model's rollout from the test trajectory."""
    t, _, q, _, u = test
    states = rollout(model.predict, q[0], t, control=u, rtol=1e-6, atol=1e-8)
    return np.linalg.norm(states[:, :2] - q[:, :2], axis=1).mean()


def evaluate(case, model, test, more_tests):
    """Field and rollout error on the test trajectory, and the mean rollout
    error over ``more_tests``."""
    _, X, _, velocity, _ = test
    field = np.linalg.norm(model.predict(X) - velocity, axis=1).mean()
    more = np.mean([rollout_error(model, other) for other in more_tests])
    return field, rollout_error(model, test), more


def run(case, seeds):
    test, more_tests = case.test(), case.more_tests()
    results, choices = {}, Counter()
    for count, seed in enumerate(seeds, 1):
        start = time.perf_counter()
        X, y, groups = data(case, seed)
        for label, model in variants(case, X, y, groups).items():
            results.setdefault(label, []).append(evaluate(case, model, test, more_tests))
            if chosen(case, model):
                choices.update([f"{label[:11]}: {chosen(case, model)}"])
        print(f"  seed {seed} ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
        table(case, results, choices, count, len(X))  # so far: a long run can be cut short


def table(case, results, choices, n_seeds, n_samples):
    print(f"{case.name}, {n_seeds} seeds, {n_samples} samples: mean (std) over seeds")
    prior = np.array(results["prior alone"])[:, 1:]
    for label, values in results.items():
        values = np.array(values)
        mean, std = values.mean(0), values.std(0)
        # 1e-3: the prior alone as a zero-signal GP rolls out to the integrator's tolerance
        no_worse = np.sum(values[:, 1:] <= prior * (1 + 1e-3), axis=0)
        print(
            f"  {label:60s} field {mean[0]:.4f} ({std[0]:.4f})  rollout {mean[1]:.4f} "
            f"({std[1]:.4f}), on 5 more {mean[2]:.4f} ({std[2]:.4f})  no worse than the "
            f"prior in {no_worse[0]}/{n_seeds}, on 5 more in {no_worse[1]}/{n_seeds}"
        )
    print(f"  kernels chosen by rollout CV: {dict(choices)}")
    # one test trajectory, ten seeds: is the NH GP's difference from the standard GP
    # more than the seeds' spread? (the standard error of the paired differences)
    for nh, standard in (
        ("NH GP, ", "standard GP, "),
        ("NH GP on prior, ", "standard GP on prior, "),
        ("NH GP, pooled, ", "standard GP, pooled, "),
    ):
        label = next((m for m in results if m.startswith(nh)), None)
        other = label and label.replace(nh, standard, 1)
        if other in results and n_seeds > 1:
            a, b = np.array(results[label]), np.array(results[other])
            spread = (a - b).std(0, ddof=1) / np.sqrt(n_seeds) / b.mean(0)
            ratios = "; ".join(
                f"{what} {r:.2f} +- {e:.2f}"
                for what, r, e in zip(
                    ("field", "rollout", "on 5 more"), a.mean(0) / b.mean(0), spread
                )
            )
            print(f"  {label.strip(', ')} / {other.strip(', ')} (+- the paired SE): {ratios}")
    sys.stdout.flush()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", type=int, nargs="?", default=10, help="number of seeds")
    parser.add_argument("which", nargs="?", default="both", choices=["disk", "robot", "both"])
    args = parser.parse_args()
    cases = {"disk": [Disk()], "robot": [Robot()], "both": [Disk(), Robot()]}[args.which]
    for case in cases:
        run(case, range(args.seeds))
