"""Fixtures of the observer tests: the observer FMU, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def observer_fmu(fmu_cache) -> Path:
    from flexlink.fmus.build import cached_fmu

    return cached_fmu("observer", fmu_cache)
