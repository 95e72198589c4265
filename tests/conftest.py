"""Test-wide settings: hypothesis runs the same examples on every CI run.

A gate that fails at random blocks work for nothing, so property tests are
derandomized by default (each test's examples come from its own name). Set
``TPMP_HYPOTHESIS=explore`` to search fresh examples, as when chasing a bug;
anything it finds belongs pinned with ``@example``.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("gate", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile("explore" if os.environ.get("TPMP_HYPOTHESIS") == "explore" else "gate")
