"""pytest set-up of the system suite: hypothesis runs derandomized, with no example database.

A property test draws the same examples on every run and machine (``derandomize=True``), and a
counterexample found once is not stored and replayed on later runs (``database=None``): it
becomes an explicit regression test instead. Tests that pass their own ``settings`` say the
same (tests/test_properties.py::test_every_hypothesis_setting_is_derandomized checks).
"""

from hypothesis import settings

settings.register_profile("nfodd", derandomize=True, database=None, deadline=None)
settings.load_profile("nfodd")
