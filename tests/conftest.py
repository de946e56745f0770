"""Test-suite settings: property tests replay the same examples in CI."""

from __future__ import annotations

import os

from hypothesis import settings

# Locally hypothesis explores new examples on every run; under CI it draws
# them from a fixed seed, so a run is repeatable (and a failure reproducible).
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
