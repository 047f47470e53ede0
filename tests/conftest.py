"""Shared test configuration: hypothesis profiles.

``ci`` (the default) is derandomized so that every run draws the same examples and a failure
reproduces; it has no per-example deadline because CasADi graph construction and the first
call of a cached builder are slow on a loaded CI machine. ``dev`` explores more, randomly:
``HYPOTHESIS_PROFILE`` is not read; select it with ``pytest --hypothesis-profile=dev``.
"""

from __future__ import annotations

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=100,
    deadline=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=500, deadline=None, print_blob=True)
settings.load_profile("ci")
