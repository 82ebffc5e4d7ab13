"""Test-suite settings shared by every piece.

Hypothesis profiles: ``ci`` (the default, sized for a 2-core CI machine, and
derandomized so that a run of the suite is repeatable: the same examples every
time) and ``thorough`` for a long, random local hunt:
``pytest --hypothesis-profile=thorough``.
"""

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "thorough", max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci")
