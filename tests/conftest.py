"""Shared fixtures: FMUs are built once per session into a temporary cache.

Every test that needs a built FMU (through :func:`fmu_cache`, directly or via another
fixture) is marked ``fmu`` at collection, so ``pytest -m "not fmu"`` runs the fast unit
tests of the cores alone (what ``benchmarks/mutation.py`` runs).

Variable coverage: a test that checks an FMU variable against an independent expectation
declares it, ``@pytest.mark.covers("FlexlinkPlant.tip_x", "FlexlinkCsmc.t_on=0.05")``
(``Model.variable`` for an output, ``Model.variable=value`` for a parameter, with the
non-default value the test sets). The declarations of every collected test are gathered
here; ``tests/test_variable_coverage.py`` fails for any output or parameter of an FMU's
model description that no test declares (with a non-default value for a parameter).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

#: ``config.stash`` key: ``{"Model.variable": [(value or None, nodeid), ...]}`` and the
#: test files collected.
COVERS = pytest.StashKey[dict]()
COLLECTED_FILES = pytest.StashKey[set]()


def pytest_addoption(parser):
    parser.addoption("--covers-json", default=None,
                     help="write the covers declarations of the collected tests to this file")


def pytest_configure(config):
    config.addinivalue_line("markers", "fmu: the test builds or runs an FMU (set automatically)")
    config.addinivalue_line(
        "markers", "covers(*names): FMU variables this test checks, 'Model.variable' for "
                   "outputs, 'Model.variable=value' (a non-default value) for parameters")


def parse_covers(name: str) -> tuple[str, str | None]:
    """``"Model.var=value"`` -> ``("Model.var", "value")``; ``"Model.var"`` -> ``(.., None)``."""
    key, sep, value = name.partition("=")
    if key.count(".") != 1 or not all(key.split(".")):
        raise pytest.UsageError(f"covers({name!r}): expected 'Model.variable[=value]'")
    return key.strip(), (value.strip() if sep else None)


#: Fixtures that build FMUs; every other FMU fixture depends on ``fmu_cache``.
_FMU_FIXTURES = frozenset({"fmu_cache", "broken_fmus"})
#: Modules whose tests all drive FMUs or the CLI (which builds them), or build the wheel
#: that ships the FMUs' sources (from the checkout: not a fast unit test).
_FMU_MODULES = frozenset({"test_cli.py", "test_compliance.py", "test_export.py",
                          "test_packaging.py"})


def pytest_collection_modifyitems(config, items):
    covers: dict[str, list] = {}
    for item in items:
        if (_FMU_FIXTURES & set(getattr(item, "fixturenames", ()))
                or item.path.name in _FMU_MODULES):
            item.add_marker(pytest.mark.fmu)
        for mark in item.iter_markers("covers"):
            for name in mark.args:
                key, value = parse_covers(name)
                covers.setdefault(key, []).append((value, item.nodeid))
    config.stash[COVERS] = covers
    config.stash[COLLECTED_FILES] = {str(item.path) for item in items}
    target = config.getoption("--covers-json")
    if target:
        Path(target).write_text(json.dumps(covers, indent=1, sort_keys=True))


@pytest.fixture(scope="session")
def fmu_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fmu-cache")


@pytest.fixture(scope="session")
def plant_fmu(fmu_cache) -> Path:
    from flexlink.fmus.build import cached_fmu

    return cached_fmu("plant", fmu_cache)


@pytest.fixture(scope="session")
def all_fmus(fmu_cache) -> dict[str, Path]:
    """Every flexlink FMU, built from the current sources, by FMU key."""
    from flexlink.fmus.build import FMU_SPECS, cached_fmu

    return {key: cached_fmu(key, fmu_cache) for key in FMU_SPECS}


@pytest.fixture(scope="session")
def descriptions(all_fmus):
    from fmpy import read_model_description

    return {key: read_model_description(str(path)) for key, path in all_fmus.items()}


@pytest.fixture(scope="session")
def paper_loop_runs(all_fmus):
    """flexlink's Gauss-Seidel run of one of the paper's loops with the FMUs' defaults
    (1 ms, 5 s), made once per session on first use (several test modules compare with
    them): ``paper_loop_runs(controller, states, modes)`` -> ``RunResult``."""
    from flexlink.orchestrator.master import CoSimulation
    from flexlink.orchestrator.system import preset

    made: dict = {}

    def run(controller: str, states: str, modes: int):
        key = (controller, states, modes)
        if key not in made:
            made[key] = CoSimulation(preset(*key, step=1e-3, stop=5.0), all_fmus).run()
        return made[key]

    return run
