"""The Python API (``flexlink.simulate``, ``flexlink.export``, ``flexlink.sweep``)
against the command line it wraps: the same job gives the same numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FLEXLINK = [sys.executable, "-m", "flexlink"]
ROOT = Path(__file__).resolve().parents[1]
#: Summary fields that measure this process's time, not the run.
TIMINGS = ("wall_time", "startup_time", "loop_time")


@pytest.fixture
def cache(fmu_cache, monkeypatch):
    """The session's FMUs for the API calls made in this process."""
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    return fmu_cache


def _cli(cache: Path, *args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([*FLEXLINK, *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "FLEXLINK_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    return proc


def _without_timings(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMINGS}


def test_import_is_cheap_and_offers_the_api():
    code = ("import sys, flexlink; heavy = [m for m in ('numpy', 'pandas', 'click', 'fmpy') "
            "if m in sys.modules]; print(heavy, callable(flexlink.simulate), "
            "callable(flexlink.export), callable(flexlink.sweep))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.split() == ["[]", "True", "True", "True"]


def test_export_stays_callable_once_its_package_is_imported():
    """flexlink.export is the package flexlink.export (importing any of its modules
    binds that name), callable as the API's export."""
    code = ("import flexlink.export.bundle, flexlink, inspect; from flexlink.api import export; "
            "print(callable(flexlink.export), flexlink.export.write_export.__name__, "
            "inspect.signature(export).parameters['master'].default)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.split() == ["True", "write_export", "jacobi"]


def test_the_default_simulation_has_the_summary_of_cosim_run_json(cache, tmp_path,
                                                                  monkeypatch):
    """simulate() with no argument runs the job `cosim run` runs by default: every field of
    its summary (the metrics to the last digit, what ran, the bindings) is the CLI's, and
    nothing is written where it runs."""
    import flexlink

    printed = json.loads(_cli(cache, "cosim", "run", "--json", "--rerun", "off", "--out",
                              str(tmp_path / "cli")).stdout)
    where = tmp_path / "cwd"
    where.mkdir()
    monkeypatch.chdir(where)
    result = flexlink.simulate()
    assert _without_timings(result.summary) == _without_timings(printed)
    assert result.summary["settling_time"] == pytest.approx(2.7, abs=0.1)  # the paper's
    assert result.folder is None and list(where.iterdir()) == []
    assert len(result.to_pandas()) == 5001
    assert repr(result) == (f"SimulationResult(status='complete', controller='fsmc', "
                            f"states='observer', settling_time={printed['settling_time']!r}, "
                            "points=5001, folder=None)")


def test_to_pandas_has_a_row_per_step_and_the_values_of_results_csv(cache, tmp_path):
    """1 s at 0.5 ms: 2001 rows, time spaced by the step, the columns and values of the
    results.csv the CLI writes for the same job (17 significant digits: the same floats);
    with out= the run folder is the CLI's."""
    import flexlink

    args = ["--step", "0.0005", "--stop", "1", "--controller", "csmc"]
    _cli(cache, "cosim", "run", *args, "--rerun", "off", "--out", str(tmp_path / "cli"))
    csv = np.loadtxt(tmp_path / "cli" / "results.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "cli" / "results.csv").read_text().splitlines()[0]
    for out in (None, tmp_path / "api"):
        result = flexlink.simulate(step=0.0005, stop=1.0, controller="csmc", out=out)
        frame = result.to_pandas()
        assert frame.index.name == "time" and len(frame) == 2001
        assert np.allclose(np.diff(frame.index), 0.0005, rtol=1e-9, atol=0)
        assert frame.index[-1] == pytest.approx(1.0, abs=1e-12)
        assert header == ",".join(f'"{c}"' for c in ["time", *frame.columns])
        np.testing.assert_array_equal(frame.index.to_numpy(), csv[:, 0])
        np.testing.assert_array_equal(frame.to_numpy(), csv[:, 1:])
    assert result.folder == tmp_path / "api"
    assert json.loads((result.folder / "summary.json").read_text()) == result.summary
    assert (result.folder / "config.toml").read_text() == \
        (tmp_path / "cli" / "config.toml").read_text()


def test_plot_draws_the_hub_angle_tip_and_torque_of_the_run(cache):
    import flexlink

    result = flexlink.simulate(stop=0.2, states="true")
    figure = result.plot()
    axes = figure.axes
    assert [ax.get_ylabel() for ax in axes] == [
        r"hub angle $\theta$ [rad]", r"tip deflection $W(L,t)$ [mm]", r"hub torque $\tau$ [N m]"]
    frame = result.to_pandas()
    for ax, column, scale in zip(axes, ("plant.theta", "plant.tip_deflection",
                                        "controller.tau"), (1.0, 1e3, 1.0), strict=True):
        x, y = ax.get_lines()[0].get_data()
        np.testing.assert_array_equal(x, frame.index.to_numpy())
        np.testing.assert_array_equal(y, scale * frame[column].to_numpy())


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"plant_modes": 3}, "plant_modes=3: allowed: 1, 2"),
    ({"controller": "pid"}, "controller='pid': allowed: 'csmc', 'fsmc'"),
    ({"stop": "long"}, "stop='long': must be a number"),
    ({"step": 0.01}, "step=0.01: it sets observer.communication_step = 0.01, which must be "
                     "in [0, 0.0078]"),
    ({"step": -1.0}, "step = -1.0: must be a finite number > 0"),
    ({"params": {"plant.payload_mass": -3.4}}, "plant.payload_mass = -3.4: must be > 0"),
    ({"params": {"arm.mass": 1.0}}, "params arm.mass: unknown instance 'arm'"),
    ({"rerun": "save"}, "rerun='save' writes run.rrd into the run folder: give out=FOLDER"),
    ({"rerun": "loud"}, "rerun='loud': allowed: save, spawn, connect, connect=URL, off"),
    ({"parquet": True}, "parquet=True writes results.parquet into the run folder: give "
                        "out=FOLDER"),
    ({"parquet": "yes"}, "parquet='yes': must be True or False"),
])
def test_a_bad_argument_is_a_value_error_naming_it(cache, kwargs, named):
    import flexlink

    with pytest.raises(ValueError) as caught:
        flexlink.simulate(**kwargs)
    assert named in str(caught.value)
    assert isinstance(caught.value, flexlink.ConfigError)


def test_every_bad_argument_is_named_at_once(cache):
    import flexlink

    with pytest.raises(flexlink.ConfigError) as caught:
        flexlink.simulate(plant_modes=3, master="euler", theta_d="x")
    assert len(caught.value.problems) == 3
    assert ("master='euler': allowed: 'gauss-seidel', 'jacobi', 'step-then-pass'"
            in caught.value.problems)


def test_a_sweep_of_two_points_has_the_rows_of_two_simulations(cache):
    """Each row's metrics are those of simulate() with the point's options (the sweep's
    worker runs the same job)."""
    import flexlink

    frame = flexlink.sweep({"controller": ["csmc", "fsmc"]}, states="true", stop=0.3,
                           workers=1)
    assert list(frame.index) == [0, 1] and list(frame["controller"]) == ["csmc", "fsmc"]
    assert list(frame["status"]) == ["complete", "complete"]
    for controller, row in zip(("csmc", "fsmc"), frame.itertuples(), strict=True):
        alone = flexlink.simulate(controller=controller, states="true", stop=0.3).summary
        for metric in ("overshoot", "max_abs_tip_deflection", "max_abs_torque", "final_time"):
            assert getattr(row, metric) == alone[metric], metric
    assert frame.loc[0, "max_abs_torque"] != frame.loc[1, "max_abs_torque"]


def test_a_sweep_axis_that_is_not_allowed_is_refused_before_anything_runs(cache):
    import flexlink

    with pytest.raises(ValueError, match=r"grid.controller: 'pid' not allowed; allowed: "
                                         r"csmc, fsmc"):
        flexlink.sweep({"controller": ["pid", "fsmc"]}, stop=0.1)


def test_export_writes_the_bundle_of_flexlink_export(cache, tmp_path):
    """flexlink.export writes the files `flexlink export` lists, with the same bytes (the
    FMUs, the SSP and the manifest; reference runs and README too)."""
    import flexlink

    cli = tmp_path / "cli"
    listed = _cli(cache, "export", str(cli), "--states", "true").stdout.splitlines()
    written = flexlink.export(tmp_path / "api", states="true")
    assert sorted(written) == sorted(line.split(": ", 1)[0] for line in listed)
    for path in written.values():
        assert path.read_bytes() == (cli / path.name).read_bytes(), path.name


def test_export_refuses_an_unvalidated_step_naming_it(cache, tmp_path):
    import flexlink
    from flexlink.export import ExportRefusedError

    with pytest.raises(ExportRefusedError, match="jacobi") as caught:
        flexlink.export(tmp_path / "x", step=0.003)
    assert isinstance(caught.value, ValueError)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match=r"^step = 0.0: must be a finite number > 0$"):
        flexlink.export(tmp_path / "x", step=0.0)


def test_the_notebook_tutorial_runs(fmu_cache, tmp_path):
    """docs/tutorials/notebook.py, run as a script (headless matplotlib), prints what it
    shows and writes nothing where it runs."""
    notebook = ROOT / "docs" / "tutorials" / "notebook.py"
    proc = subprocess.run([sys.executable, str(notebook)], capture_output=True, text=True,
                          cwd=tmp_path, timeout=600,
                          env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache),
                               "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("complete 2.7")
    assert "None - too short to tell" in lines
    assert ("step=0.01: it sets observer.communication_step = 0.01, which must be in "
            "[0, 0.0078]") in lines
    rms = next(line for line in lines if line.startswith("torque RMS at rest"))
    mine, summary = (float(w) for w in rms.replace("(", " ").split() if w[0].isdigit())
    assert mine == summary  # the DataFrame over t > 3.5 s gives the summary's figure
    assert list(tmp_path.iterdir()) == []
