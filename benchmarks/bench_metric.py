"""Does the projection's metric repair the sleigh's rollout? P_M against P.

``output_covariance="independent"`` (each output its own kernel) is the
recommended NH GP, but on the Chaplygin sleigh its rollout error is above the
best standard GP's (bench_accuracy.py). The projection P = I - A^+ A corrects
a latent g that violates A g = 0 in every output at once; the sleigh's
A = [-sin theta, cos theta, -a] moves a/(1 + a^2) = 40% of the sideways
error of the (x, y) outputs into the heading rate, which the rollout
integrates. Gauss' principle's metric M chooses which outputs take the
correction: P_M = I - M^-1 A^T (A M^-1 A^T)^-1 A leaves an output of large
weight alone. For every system, over ``--seeds`` data seeds, the field and
rollout errors (as in bench_accuracy.py) of the NH GP with "independent" and:

* M = I (the paper's P);
* angles kept: ``DiagonalMetric`` with 1 on the positions and 1e3 on the
  system's angle coordinates, so the constraint corrects the positions'
  rates, never an angle's;
* data scale: M = diag(1 / var(y_j)), the outputs of small spread kept;
* prior: M = (sum_r W_r)^-1 from a first fit with M = I, then a second fit
  (the metric of conditioning the prior on A g = 0 at each point);
* learned: a diagonal M whose log10 weights (all but the first) the marginal
  likelihood learns (a Parametric metric).

Each is divided by the best standard GP (the independent scikit-learn GPs or
the standard vector GP with W = I).

Usage: python benchmarks/bench_metric.py [--seeds 10] [--jobs 2] [--systems ...]
"""

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.multioutput import MultiOutputRegressor

from sknhgp import NonholonomicGPRegressor
from sknhgp.constraints import DiagonalMetric, Parametric

sys.path.insert(0, str(Path(__file__).parent))
from bench_accuracy import errors, systems  # noqa: E402


class FixedMetric:
    """M(X) = M at every point (a full M: the prior's)."""

    def __init__(self, M):
        self.M = np.asarray(M, dtype=float)

    def __call__(self, X):
        return np.broadcast_to(self.M, (len(X),) + self.M.shape).copy()


class LearnedDiagonalMetric(Parametric):
    """M = diag(1, 10**w1, 10**w2, 10**w3)[:n, :n] (P_M does not change with M's scale)."""

    learnable = ("w1", "w2", "w3")

    def __init__(self, n=3, w1=0.0, w2=0.0, w3=0.0, w1_bounds=(-3.0, 3.0)):
        self.n, self.w1, self.w2, self.w3 = n, w1, w2, w3
        self.w1_bounds = w1_bounds

    @property
    def w2_bounds(self):
        return self.w1_bounds if self.n > 2 else "fixed"

    @property
    def w3_bounds(self):
        return self.w1_bounds if self.n > 3 else "fixed"

    def __call__(self, X):
        return DiagonalMetric(10.0 ** np.array([0.0, self.w1, self.w2, self.w3])[: self.n])(X)


def nh(system, kernel, metric):
    return NonholonomicGPRegressor(
        kernel(),
        constraint=system.constraint,
        metric=metric,
        normalize_y=True,
        output_covariance="independent",
    )


def run(name, seed):
    system, kernel = systems()[name]
    X, y = system.training_data(random_state=seed)
    n = y.shape[1]
    kept = np.ones(n)
    kept[list(system.angles)] = 1e3
    models = {
        "independent GPs": MultiOutputRegressor(
            GaussianProcessRegressor(kernel(), normalize_y=True)
        ),
        "standard, W = I": NonholonomicGPRegressor(kernel(), normalize_y=True),
        "NH, M = I": nh(system, kernel, None),
        "NH, angles kept": nh(system, kernel, DiagonalMetric(kept)),
        "NH, data scale": nh(system, kernel, DiagonalMetric(1 / np.var(y, axis=0))),
        "NH, learned": nh(system, kernel, LearnedDiagonalMetric(n)),
    }
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for label, model in models.items():
            model.fit(X, y)
            out[label] = errors(system, model.predict)
        prior = np.linalg.inv(np.sum(models["NH, M = I"].output_covariance_, axis=0))
        model = nh(system, kernel, FixedMetric(prior)).fit(X, y)
        out["NH, prior (2 fits)"] = errors(system, model.predict)
    return name, out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    default = [s for s in systems() if not s.startswith("disk")]
    parser.add_argument("--systems", nargs="*", default=default)
    args = parser.parse_args()
    started = time.perf_counter()
    results = Parallel(n_jobs=args.jobs)(
        delayed(run)(name, seed) for name in args.systems for seed in range(args.seeds)
    )
    for name in args.systems:
        table = {}
        for _, out in (r for r in results if r[0] == name):
            for label, values in out.items():
                table.setdefault(label, []).append(values)
        means = {label: np.mean(values, axis=0) for label, values in table.items()}
        best = [min(means[m][k] for m in ("independent GPs", "standard, W = I")) for k in (0, 1)]
        print(
            f"\n{name} ({args.seeds} seeds): field, rollout error, ratios to the best standard GP"
        )
        for label, (field, planar) in means.items():
            mark = "" if field <= best[0] and planar <= best[1] else "   <- above 1.0"
            mark = mark if label.startswith("NH") else ""
            print(
                f"  {label:20s} {field:8.4f} {planar:8.4f}   "
                f"x{field / best[0]:5.2f} x{planar / best[1]:5.2f}{mark}"
            )
    print(f"\n{time.perf_counter() - started:.0f} s in all")


if __name__ == "__main__":
    main()
