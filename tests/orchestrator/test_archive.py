"""An FMU archive opened by a later run: its model description comes from the pickle
the first run kept, equal to fmpy's parse, and a damaged pickle is parsed again."""

from __future__ import annotations

import fmpy
import pytest
from flexlink.orchestrator import archive
from fmpy import read_model_description


def _signature(description):
    """What the master takes from a model description."""
    return (description.fmiVersion, description.guid, description.coSimulation.modelIdentifier,
            description.coSimulation.canHandleVariableCommunicationStepSize,
            [(v.name, v.valueReference, v.type, v.causality, v.variability, v.initial, v.start,
              getattr(v, "min", None), getattr(v, "max", None))
             for v in description.modelVariables],
            [(u.variable.name, [d.name for d in (u.dependencies or [])])
             for u in description.outputs])


@pytest.fixture
def fresh(monkeypatch):
    """No archive opened in this process yet (as in a new run)."""
    monkeypatch.setattr(archive, "_OPENED", {})


@pytest.mark.parametrize("key", ["plant", "observer", "fsmc"])
def test_a_later_run_reads_the_kept_description_without_parsing(all_fmus, tmp_path, fresh,
                                                                 monkeypatch, key):
    first = archive.open_fmu(all_fmus[key], tmp_path)
    kept = first.unzipdir.with_name(
        f"{first.unzipdir.name}.description-fmpy-{fmpy.__version__}.pickle")
    assert kept.is_file()
    parsed = read_model_description(str(all_fmus[key]))
    assert _signature(first.description) == _signature(parsed)

    def no_parse(*args, **kwargs):
        raise AssertionError("parsed again")

    monkeypatch.setattr(archive, "_OPENED", {})
    monkeypatch.setattr(archive, "read_model_description", no_parse)
    again = archive.open_fmu(all_fmus[key], tmp_path)
    assert again.description is not first.description
    assert _signature(again.description) == _signature(parsed)


def test_a_damaged_pickle_is_parsed_again_and_replaced(all_fmus, tmp_path, fresh, monkeypatch):
    first = archive.open_fmu(all_fmus["plant"], tmp_path)
    kept = first.unzipdir.with_name(
        f"{first.unzipdir.name}.description-fmpy-{fmpy.__version__}.pickle")
    kept.write_bytes(kept.read_bytes()[:40])
    monkeypatch.setattr(archive, "_OPENED", {})
    again = archive.open_fmu(all_fmus["plant"], tmp_path)
    assert _signature(again.description) == _signature(first.description)
    assert len(kept.read_bytes()) > 40
    assert not list(tmp_path.rglob(".*.pickle.*"))  # no staging file left
