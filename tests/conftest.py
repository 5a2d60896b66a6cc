"""Shared fixtures: FMUs are built once per session into a temporary cache."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fmu-cache")


@pytest.fixture(scope="session")
def plant_fmu(fmu_cache) -> Path:
    from flexlink.fmus.build import cached_fmu

    return cached_fmu("plant", fmu_cache)
