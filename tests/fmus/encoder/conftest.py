"""Fixtures of the encoder tests: the encoder FMU, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def encoder_fmu(fmu_cache) -> Path:
    from flexlink.fmus.build import cached_fmu

    return cached_fmu("encoder", fmu_cache)
