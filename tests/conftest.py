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
