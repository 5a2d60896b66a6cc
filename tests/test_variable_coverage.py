"""Every output and parameter of every FMU is checked by some test (meta-test).

The variables come from the FMUs' model descriptions, the declarations from the
``covers`` markers of the whole test tree (see ``tests/conftest.py``). A variable added
to an FMU without a test that declares it fails here, by name. A parameter counts only
with a declared value different from its start value (a test at the default does not
show that the parameter is used).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import COLLECTED_FILES, COVERS

TESTS = Path(__file__).resolve().parent
CHECKED_CAUSALITIES = ("output", "parameter")


def _same(kind: str, value: str, start: str) -> bool:
    """Whether a declared value equals the start value, compared as ``kind``."""
    if kind == "Real":
        return float(value) == float(start)
    if kind == "Integer":
        return int(value) == int(start)
    if kind == "Boolean":
        return (value.strip().lower() in ("1", "true")) == (start.strip().lower() in ("1", "true"))
    return value.strip().strip("'\"") == start


def uncovered(table: dict[str, list[tuple[str, str, str, str]]],
              covers: dict[str, list]) -> list[str]:
    """Problems of a variable table against the declarations, one sentence each.

    Parameters
    ----------
    table : dict
        ``{model: [(name, causality, type, start), ...]}`` (start as text, ``""`` if none).
    covers : dict
        ``{"Model.variable": [(value or None, test id), ...]}``.
    """
    problems = []
    known = set()
    for model, variables in sorted(table.items()):
        for name, causality, kind, start in variables:
            key = f"{model}.{name}"
            known.add(key)
            if causality not in CHECKED_CAUSALITIES:
                continue
            declared = covers.get(key, [])
            if not declared:
                problems.append(f"{key} ({causality}): no test declares it")
                continue
            if causality == "parameter":
                values = [v for v, _ in declared if v is not None]
                if not values:
                    problems.append(f"{key} (parameter): declared without a value "
                                    f"(use covers('{key}=VALUE'))")
                elif all(_same(kind, v, start) for v in values):
                    problems.append(f"{key} (parameter): only declared at its start value "
                                    f"{start}")
    for key in sorted(set(covers) - known):
        if key.split(".")[0] in table:
            problems.append(f"{key}: declared by {covers[key][0][1]} but not in the model "
                            "description")
    return problems


def _table(descriptions) -> dict[str, list[tuple[str, str, str, str]]]:
    return {md.modelName: [(v.name, v.causality, v.type, str(v.start or ""))
                           for v in md.modelVariables]
            for md in descriptions.values()}


def _declarations(config, tmp_path) -> dict[str, list]:
    """The covers of the whole test tree: this session's, or a collection of it."""
    every_file = {str(p) for p in TESTS.rglob("test_*.py")}
    if every_file <= config.stash.get(COLLECTED_FILES, set()):
        return config.stash[COVERS]
    target = tmp_path / "covers.json"
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         f"--covers-json={target}", str(TESTS)],
        capture_output=True, text=True, cwd=TESTS.parent, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return {k: [tuple(x) for x in v] for k, v in json.loads(target.read_text()).items()}


def test_every_output_and_parameter_is_covered(descriptions, request, tmp_path):
    table = _table(descriptions)
    assert set(table) == {"FlexlinkPlant", "FlexlinkCsmc", "FlexlinkFsmc", "FlexlinkObserver",
                          "FlexlinkKalmanObserver", "FlexlinkEncoder"}
    problems = uncovered(table, _declarations(request.config, tmp_path))
    assert not problems, "variables without a test:\n  " + "\n  ".join(problems)


SYNTHETIC = {"Toy": [("u", "input", "Real", "0"), ("y", "output", "Real", ""),
                     ("z", "output", "Real", ""), ("gain", "parameter", "Real", "2"),
                     ("mode", "parameter", "Integer", "1"),
                     ("on", "parameter", "Boolean", "true")]}


def test_the_check_names_an_uncovered_variable():
    covers = {"Toy.y": [(None, "t1")], "Toy.gain": [("2.0", "t2")],
              "Toy.mode": [(None, "t3")], "Toy.on": [("false", "t4")],
              "Toy.gone": [(None, "t5")]}
    assert uncovered(SYNTHETIC, covers) == [
        "Toy.z (output): no test declares it",
        "Toy.gain (parameter): only declared at its start value 2",
        "Toy.mode (parameter): declared without a value (use covers('Toy.mode=VALUE'))",
        "Toy.gone: declared by t5 but not in the model description",
    ]
    # covering them (a non-default value for each parameter) clears every problem; the
    # input needs no declaration
    covers.update({"Toy.z": [(None, "t6")], "Toy.gain": [("2.0", "t2"), ("3.5", "t7")],
                   "Toy.mode": [("2", "t3")]})
    del covers["Toy.gone"]
    assert uncovered(SYNTHETIC, covers) == []


def test_markers_are_collected_from_the_test_tree(request, tmp_path):
    # this very module declares nothing; the plant's tests declare tip_x
    declarations = _declarations(request.config, tmp_path)
    assert any("test_plant" in test for _, test in declarations.get("FlexlinkPlant.tip_x", []))


@pytest.mark.parametrize("bad", ["tip_x", "A.b.c", ".x"])
def test_malformed_declaration_is_a_usage_error(bad):
    from .conftest import parse_covers

    with pytest.raises(pytest.UsageError, match="expected 'Model.variable"):
        parse_covers(bad)
