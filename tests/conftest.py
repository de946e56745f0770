"""Test-suite settings: property tests replay the same examples in CI; the plugin's fixtures mark e2e."""

from __future__ import annotations

import os
import signal

import pytest
from hypothesis import settings

#: The pytest plugin's fixtures that start a hytaq-sitl process.
_EMULATOR_FIXTURES = {"hytaq_vehicle", "hytaq_sitl"}

# Locally hypothesis explores new examples on every run; under CI it draws
# them from a fixed seed, so a run is repeatable (and a failure reproducible).
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

# A non-interactive shell starts a background job with SIGINT ignored, and
# an ignored signal stays ignored in every program started from it: the
# tools these tests interrupt (Ctrl-C) would never see it. Handled here, it
# is back to its default in each child, as when run from a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test that uses the plugin's emulator fixtures is end to end, wherever it lives."""
    for item in items:
        if _EMULATOR_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.e2e)
