"""Property-based fuzzing of matedit's input doors (issue #17): hypothesis strategies per door
(:mod:`tests.fuzz.strategies`), the oracle that runs one generated input through its door and checks the
property (:mod:`tests.fuzz.doors`), and committed regression inputs (``regressions/*.json``).

The property: exit 0 with finite outputs, or exit 2 with one ``matedit: error:`` message naming the input
-- never exit 1, never a traceback, never NaN in a file, never a partial output. ``tests/test_fuzz.py`` runs
the CI profile (fixed seed, small budget); ``scripts/fuzz.py`` the long one.
"""
from hypothesis import HealthCheck, settings

_QUIET = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much,
          HealthCheck.function_scoped_fixture]
#: CI: the same inputs on every run (derandomize), no example database, no deadline (renders vary in time).
settings.register_profile("ci", derandomize=True, deadline=None, database=None, suppress_health_check=_QUIET,
                          print_blob=True)
#: The long profile of scripts/fuzz.py: seeded by the script (``--seed``), no database, no deadline.
settings.register_profile("long", derandomize=False, deadline=None, database=None, suppress_health_check=_QUIET)
