"""Test-wide settings.

Hypothesis draws the same examples on every run by default ("ci"), so a clean-clone
run is reproducible (two property tests each failed once on a rare draw, and their
tolerances were corrected). ``HYPOTHESIS_PROFILE=explore make test`` draws new examples
each run, to look for more.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
