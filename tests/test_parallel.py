"""Parallel tuning on all cores (loky) and on a cluster through joblib's dask backend."""

import joblib
import numpy as np
import pytest
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.systems import Unicycle

pytestmark = pytest.mark.slow  # demonstrations and clusters: minutes

UNICYCLE = Unicycle(n_train=60)
GRID = {"kernel__k2__length_scale": [0.3, 1.0, 3.0], "alpha": [1e-3, 1e-2]}


def search(estimator, n_jobs):
    X, y = UNICYCLE.training_data(random_state=0)
    return GridSearchCV(estimator, GRID, cv=3, n_jobs=n_jobs).fit(X, y)


def estimators():
    kernel = C(1.0) * RBF(1.0)
    common = dict(constraint=UNICYCLE.constraint, optimizer=None)
    return [
        NonholonomicGPRegressor(kernel, **common),
        SparseNonholonomicGPRegressor(kernel, n_inducing=20, random_state=0, **common),
    ]


@pytest.mark.parametrize("estimator", estimators(), ids=["exact", "sparse"])
def test_all_cores_give_the_serial_result(estimator):
    serial = search(estimator, n_jobs=1)
    parallel = search(estimator, n_jobs=-1)
    np.testing.assert_allclose(
        parallel.cv_results_["mean_test_score"], serial.cv_results_["mean_test_score"]
    )


def test_dask_cluster_gives_the_serial_result():
    distributed = pytest.importorskip("distributed")
    serial = search(estimators()[0], n_jobs=1)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with distributed.Client(cluster):
            with joblib.parallel_backend("dask"):
                clustered = search(estimators()[0], n_jobs=-1)
    np.testing.assert_allclose(
        clustered.cv_results_["mean_test_score"], serial.cv_results_["mean_test_score"]
    )
