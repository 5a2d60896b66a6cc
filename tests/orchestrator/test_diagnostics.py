"""A diagnostic never ends the run: an instance whose outputs feed no other instance
(the observer beside a controller on true states) that fails is recorded as failed, its
columns are NaN from then on, and the loop goes on exactly as it would without it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.system import parse_system, preset

#: 0.8 x 71.70 GPa: the observer (designed for the nominal link) diverges at about
#: 0.21 s beside the CSMC on true states; the plant itself runs on until about 1 s.
SOFT_LINK = 57.36e9
STOP = 0.4


def _soft(states: str, stop: float = STOP):
    spec = preset("csmc", states, 2, stop=stop)
    spec.instances["plant"].parameters["youngs_modulus"] = SOFT_LINK
    return spec


def _without_observer(spec):
    data = spec.to_dict()
    del data["instances"]["observer"]
    data["connections"] = [c for c in data["connections"]
                           if not (c["from"].startswith("observer.")
                                   or c["to"].startswith("observer."))]
    return parse_system(data)


def test_the_diagnostics_are_the_instances_that_feed_nothing(all_fmus):
    assert CoSimulation(preset("csmc", "true", 2), all_fmus).diagnostics == {"observer"}
    assert CoSimulation(preset("fsmc", "true", 1, sensor="encoder"),
                        all_fmus).diagnostics == {"observer"}
    assert CoSimulation(preset("csmc", "observer", 2), all_fmus).diagnostics == set()


def test_a_failed_diagnostic_is_recorded_and_the_loop_goes_on_unchanged(all_fmus):
    spec = _soft("true")
    result = CoSimulation(spec, all_fmus).run()
    assert result.complete and result.status == "complete"
    assert list(result.failed_instances) == ["observer"]
    failure = result.failed_instances["observer"]
    assert 0.1 < failure.time < STOP
    assert "diverged" in str(failure)
    assert result.final_time == pytest.approx(STOP)
    after = result.time >= failure.time - 1e-12
    for name in ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat", "innovation"):
        column = result.column(f"observer.{name}")
        assert np.isnan(column[after]).all(), name
        assert np.isfinite(column[~after]).all(), name
    # The independent expectation: the same loop without the observer at all.
    alone = CoSimulation(_without_observer(spec), all_fmus).run()
    assert alone.complete and not alone.failed_instances
    for column in alone.columns:
        np.testing.assert_array_equal(result.column(column), alone.column(column), column)


def test_a_failure_of_an_instance_that_feeds_another_still_ends_the_run(all_fmus):
    """On the observer's estimates the observer feeds the controller: its failure (or
    the plant's) is the run's."""
    result = CoSimulation(_soft("observer", stop=1.0), all_fmus).run()
    assert result.status == "failed"
    assert result.error.instance in ("observer", "plant")
    assert not result.failed_instances
    assert result.final_time < 1.0


def test_the_summary_and_the_printed_status_name_the_failed_diagnostic(fmu_cache, all_fmus,
                                                                        tmp_path):
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "flexlink", "cosim", "run", "--controller", "csmc", "--states",
         "true", "--design", "paper", "--param", f"plant.youngs_modulus={SOFT_LINK}",
         "--stop", str(STOP), "--rerun", "off", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache)})
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"
    assert summary["error"] is None
    failure = summary["failed_instances"]["observer"]
    assert 0.1 < failure["time"] < STOP and "diverged" in failure["error"]
    status_line = next(line for line in done.stdout.splitlines() if line.startswith("status"))
    assert "observer failed at t = " in status_line and "the loop went on" in status_line
