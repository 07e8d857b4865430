"""Test-wide settings.

Hypothesis's per-example deadline is a timed check: the first example of a
test that reaches a compiled kernel pays numba's compile or cache load, and a
loaded CI machine can stall any example, so a deadline would fail tests for
reasons unrelated to what they check. Speed is measured by bench/, not here.
"""

from hypothesis import settings

settings.register_profile("massol", deadline=None)
settings.load_profile("massol")
