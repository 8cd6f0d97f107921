import os

from hypothesis import HealthCheck, settings

# "sknhgp" keeps the suite fast; SKNHGP_HYPOTHESIS=stress searches harder.
settings.register_profile(
    "sknhgp", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "stress", max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("SKNHGP_HYPOTHESIS", "sknhgp"))


def pytest_configure(config):
    """One BLAS thread per pytest-xdist worker: the workers already fill the cores,
    and BLAS threads of several processes spinning against each other run many
    times slower than one thread each."""
    if hasattr(config, "workerinput"):
        from threadpoolctl import threadpool_limits

        config._sknhgp_blas_limit = threadpool_limits(1, user_api="blas")
