"""End-to-end tests of ``flexlink cosim run`` (click's CliRunner and real subprocesses)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from flexlink.cli import main

from .bands import REGRESSION, SETTLING_SAMPLES, independent, regression_guard


@pytest.fixture(scope="module")
def runner(fmu_cache):
    os.environ["FLEXLINK_CACHE"] = str(fmu_cache)
    return CliRunner()


def _env(fmu_cache):
    return {**os.environ, "FLEXLINK_CACHE": str(fmu_cache)}


def _run(runner, tmp_path, *args):
    out = tmp_path / "run"
    result = runner.invoke(main, ["cosim", "run", "--out", str(out), *args])
    return result, out


def _read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


# The bounds (controller and observer issues) for the paper's scenarios.
@pytest.fixture(scope="module")
def scenario_summaries(runner, tmp_path_factory):
    summaries = {}
    for controller in ("csmc", "fsmc"):
        for states in ("true", "observer"):
            for modes in ("1", "2"):
                out = tmp_path_factory.mktemp(f"{controller}-{states}-{modes}")
                # the paper's constants: the figures below are the paper's
                result = runner.invoke(main, [
                    "cosim", "run", "--controller", controller, "--states", states,
                    "--plant-modes", modes, "--design", "paper", "--rerun", "off", "--json",
                    "--out", str(out)])
                assert result.exit_code == 0, result.output
                summaries[controller, states, int(modes)] = json.loads(result.stdout)
    return summaries


def test_fidelity_csmc_true_states_reproduces_the_paper(scenario_summaries):
    """Fidelity band (tests/bands.py): the paper prints 2.7 s, 10.8 mm, 232 N m to 2-3
    digits and leaves theta_d and F3 to be inferred: 0.1 s and 5 %."""
    s = scenario_summaries["csmc", "true", 1]
    assert s["settling_time"] == pytest.approx(2.7, abs=0.1)
    assert s["max_abs_tip_deflection"] == pytest.approx(10.8e-3, rel=0.05)
    assert s["max_abs_torque"] == pytest.approx(232.0, rel=0.05)


def test_fidelity_fsmc_true_states_reproduces_the_paper(scenario_summaries):
    """Fidelity band: the FSMC's membership functions are only drawn in the paper (Figs.
    2-3) and were fitted here (README): 10 % (measured 3.8 % on the tip)."""
    f, c = scenario_summaries["fsmc", "true", 1], scenario_summaries["csmc", "true", 1]
    assert f["max_abs_tip_deflection"] == pytest.approx(4.08e-3, rel=0.10)
    assert f["max_abs_torque"] == pytest.approx(87.4, rel=0.10)
    assert abs(f["settling_time"] - c["settling_time"]) <= 0.10 * c["settling_time"]


SCENARIOS = [(c, s, m) for c in ("csmc", "fsmc") for s in ("true", "observer") for m in (1, 2)]


@pytest.mark.parametrize("scenario", SCENARIOS, ids=["-".join(map(str, s)) for s in SCENARIOS])
def test_regression_guards_on_the_headline_figures(scenario_summaries, scenario):
    """Regression guards (tests/bands.py): settling time, overshoot, max |tip| and
    max |torque| of `flexlink cosim run` within 0.5 % of the independent closed loop."""
    got, want = scenario_summaries[scenario], independent(*scenario)
    name = "-".join(map(str, scenario))
    regression_guard(got["settling_time"], want["settling_time"], f"{name} settling",
                     absolute=SETTLING_SAMPLES)
    for key in ("overshoot", "max_abs_tip_deflection", "max_abs_torque"):
        regression_guard(got[key], want[key], f"{name} {key}")
    if scenario[1] == "observer":
        # estimation errors after 0.1 s: the plant's integrator differs from the
        # independent one at 1e-8 rad, so these small differences get 5 %
        for state, value in got["max_abs_estimation_error"].items():
            regression_guard(value, want["max_abs_estimation_error"][state],
                             f"{name} estimation error {state}", rel=10 * REGRESSION)


@pytest.mark.parametrize("modes", [1, 2])
@pytest.mark.parametrize("controller", ["csmc", "fsmc"])
def test_regression_guard_on_the_observer_peak_ratios(scenario_summaries, controller, modes):
    """The loop on estimates over the loop on true states (the README's ratios, e.g. 2.12
    for the FSMC's tip on two modes): within 0.5 % of the independent ratio."""
    est, true = scenario_summaries[controller, "observer", modes], \
        scenario_summaries[controller, "true", modes]
    want_est, want_true = independent(controller, "observer", modes), \
        independent(controller, "true", modes)
    for key in ("max_abs_tip_deflection", "max_abs_torque"):
        regression_guard(est[key] / true[key], want_est[key] / want_true[key],
                         f"{controller}-{modes} {key} ratio")


@pytest.mark.parametrize("modes", [1, 2])
def test_fsmc_halves_deflection_and_torque(scenario_summaries, modes):
    f, c = scenario_summaries["fsmc", "true", modes], scenario_summaries["csmc", "true", modes]
    assert f["max_abs_tip_deflection"] <= 0.5 * c["max_abs_tip_deflection"]
    assert f["max_abs_torque"] <= 0.5 * c["max_abs_torque"]


@pytest.mark.parametrize("controller", ["csmc", "fsmc"])
@pytest.mark.parametrize("modes", [1, 2])
def test_loop_on_luenberger_estimates_is_as_good(scenario_summaries, controller, modes):
    est, true = scenario_summaries[controller, "observer", modes], \
        scenario_summaries[controller, "true", modes]
    assert est["settling_time"] == pytest.approx(true["settling_time"], rel=0.05)
    assert est["max_abs_tip_deflection"] <= 2.5 * true["max_abs_tip_deflection"]
    assert est["max_abs_torque"] <= 2.5 * true["max_abs_torque"]
    errors = est["max_abs_estimation_error"]
    assert set(errors) == {"theta", "q1", "theta_dot", "q1_dot"}
    assert errors["theta"] < 1e-3 and errors["q1"] < 2e-3


def test_summary_has_the_documented_keys(scenario_summaries):
    s = scenario_summaries["fsmc", "observer", 2]
    for key in ("settling_time", "overshoot", "max_abs_tip_deflection", "max_abs_torque",
                "max_abs_estimation_error", "wall_time"):
        assert key in s
    assert s["status"] == "complete" and s["error"] is None
    # overshoot in % of theta_d (the regression guards check its value)
    assert s["overshoot"] == pytest.approx(independent("fsmc", "observer", 2)["overshoot"],
                                           rel=REGRESSION)


def test_default_run_writes_results_config_and_rrd(runner, tmp_path):
    result, out = _run(runner, tmp_path, "--stop", "0.5")
    assert result.exit_code == 0, result.output
    assert "2 % settling time" in result.output and "max |torque|" in result.output
    header, data = _read_csv(out / "results.csv")
    assert header[0] == "time" and "plant.theta" in header and "controller.tau" in header
    assert data.shape == (501, len(header))
    assert np.all(np.isfinite(data))
    config = (out / "config.toml").read_text()
    assert 'fmu = "fsmc"' in config and "n_modes = 2" in config
    # the saved configuration repeats the run exactly
    again, out2 = _run(runner, tmp_path / "again", "--config", str(out / "config.toml"),
                       "--rerun", "off")
    assert again.exit_code == 0, again.output
    assert (out2 / "results.csv").read_bytes() == (out / "results.csv").read_bytes()
    assert (out / "run.rrd").stat().st_size > 0


def test_rrd_signals_equal_the_csv_and_blueprint_is_present(runner, tmp_path):
    import rerun.chunk as rc

    result, out = _run(runner, tmp_path, "--stop", "0.6", "--controller", "csmc")
    assert result.exit_code == 0, result.output
    header, data = _read_csv(out / "results.csv")
    reader = rc.RrdReader(out / "run.rrd")
    logged: dict[str, list] = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        times = batch.column("time").cast("int64").to_numpy() / 1e9
        values = [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
        logged.setdefault(chunk.entity_path, []).extend(zip(times, values, strict=True))
    from flexlink.orchestrator.rerun_recording import ESTIMATE_STARTUP

    startup = data[:, 0] < ESTIMATE_STARTUP - 1e-9
    for name, scale in (("plant.theta", 1.0), ("plant.tip_deflection", 1e3),  # mm
                        ("controller.tau", 1.0), ("controller.s", 1.0), ("controller.phi", 1.0),
                        ("observer.theta_hat", 1.0)):
        series = sorted(logged["/" + name.replace(".", "/")])
        t, v = np.array(series).T
        rows = ~startup if name.startswith("observer.") else slice(None)
        np.testing.assert_allclose(t, data[rows, 0], atol=1e-9)
        np.testing.assert_array_equal(v, scale * data[rows, header.index(name)])
    early = np.array(sorted(logged["/observer_startup/theta_hat"])).T
    np.testing.assert_array_equal(early[1], data[startup, header.index("observer.theta_hat")])
    assert "/estimation_error/theta" in logged and "/reference/theta_d" in logged
    blueprints = reader.blueprints()
    assert blueprints
    views = {c.entity_path for c in reader.stream(store=blueprints[0])
             if c.entity_path.startswith("/view/") and c.entity_path.count("/") == 2}
    # CSMC: the beam, hub angle (+ its error), tip, torque, q21 / theta_dot / q21_dot
    # against their estimates (+ each error), s, Phi, the 4 start-up estimates
    assert len(views) == 17


def test_two_runs_give_identical_csv(runner, tmp_path):
    a, out_a = _run(runner, tmp_path / "a", "--stop", "0.3", "--rerun", "off")
    b, out_b = _run(runner, tmp_path / "b", "--stop", "0.3", "--rerun", "off")
    assert a.exit_code == b.exit_code == 0
    assert (out_a / "results.csv").read_bytes() == (out_b / "results.csv").read_bytes()


@pytest.mark.parametrize(("args", "fragments"), [
    (["--step", "0"], ["--step 0.0", "> 0"]),
    (["--step", "nan"], ["--step nan", "finite"]),
    (["--step", "2", "--stop", "1"], ["--step 2.0", "must not exceed --stop 1.0"]),
    (["--theta-d", "0"], ["--theta-d 0.0", "non-zero"]),
    (["--param", "controller.theta_d"], ["expected INSTANCE.NAME=VALUE"]),
    (["--param", "robot.mass=3"], ["unknown instance 'robot'", "known: controller"]),
    (["--param", "controller.gain=3"], ["controller.gain: not a parameter of fsmc"]),
    (["--rerun", "sometimes"], ["--rerun 'sometimes'", "allowed: save, spawn"]),
])
def test_bad_input_is_rejected_before_running(runner, tmp_path, args, fragments):
    result, out = _run(runner, tmp_path, *args)
    assert result.exit_code == 2
    for fragment in fragments:
        assert fragment in result.output
    assert not out.exists()  # nothing ran, nothing was written


def test_unknown_choice_and_config_key(runner, tmp_path):
    result, _ = _run(runner, tmp_path, "--controller", "pid")
    assert result.exit_code == 2 and "'pid' is not one of 'csmc', 'fsmc'" in result.output
    config = tmp_path / "bad.toml"
    config.write_text('[experiment]\nstep = 0.001\nhorizon = 3\n[instances.p]\nfmu = "plant"\n')
    result, out = _run(runner, tmp_path, "--config", str(config))
    assert result.exit_code == 2
    assert "experiment: unknown key 'horizon'" in result.output
    assert not out.exists()


def test_fmu_failure_writes_partial_results(runner, tmp_path):
    # The paper's sliding-mode observer makes the two-mode loop diverge.
    result, out = _run(runner, tmp_path, "--controller", "csmc", "--param",
                       "observer.kind=sliding-mode")
    assert result.exit_code == 1
    assert "failed at t = " in result.output and "fmi2DoStep returned error" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "failed at t =" in summary["error"]
    header, data = _read_csv(out / "results.csv")
    assert 1 < len(data) < 5001
    assert data[-1, 0] == pytest.approx(summary["final_time"])
    assert np.all(np.isfinite(data))
    assert (out / "run.rrd").stat().st_size > 0


def test_subprocess_json_run(fmu_cache, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "flexlink.cli", "cosim", "run", "--stop", "0.4", "--json",
         "--rerun", "off", "--out", str(tmp_path / "sub")],
        capture_output=True, text=True, env=_env(fmu_cache), timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["max_abs_torque"] > 1.0 and summary["wall_time"] > 0
    assert proc.stderr == ""  # no progress bar when stderr is not a terminal


def test_ctrl_c_writes_partial_results_and_exits_130(fmu_cache, tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexlink.cli", "cosim", "run", "--stop", "600", "--rerun",
         "save", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(fmu_cache))
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".interrupted.partial-*/config.toml")) \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    header, data = _read_csv(out / "results.csv")
    assert len(data) > 10 and np.all(np.isfinite(data))
    assert data[-1, 0] == pytest.approx(summary["final_time"])


def test_unreachable_viewer_warns_and_the_run_goes_on(runner, tmp_path):
    start = time.perf_counter()
    result, out = _run(runner, tmp_path, "--stop", "0.2",
                       "--rerun", "connect=rerun+http://127.0.0.1:9/proxy")
    assert result.exit_code == 0, result.output
    assert "Warning: no Rerun viewer listening at rerun+http://127.0.0.1:9/proxy" in result.output
    assert (out / "results.csv").exists() and not (out / "run.rrd").exists()
    assert time.perf_counter() - start < 30  # no gRPC retry stall


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viewer_that_cannot_start_warns_and_the_run_goes_on(fmu_cache, tmp_path):
    # no 'rerun' executable, and a port no viewer of this machine holds (9876 may be)
    env = {**_env(fmu_cache), "PATH": "/usr/bin:/bin", "FLEXLINK_RERUN_PORT": str(_free_port())}
    proc = subprocess.run(
        [sys.executable, "-m", "flexlink.cli", "cosim", "run", "--stop", "0.2", "--rerun",
         "spawn", "--out", str(tmp_path / "spawn")],
        capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Warning: could not start the Rerun viewer" in proc.stderr
    assert (tmp_path / "spawn" / "results.csv").exists()


def _fake_rerun(tmp_path, monkeypatch, script: str) -> None:
    """A ``rerun`` on PATH that runs the shell ``script`` instead of the viewer."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    fake = bindir / "rerun"
    fake.write_text(f"#!/bin/sh\n{script}\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bindir}:{os.environ['PATH']}")


def test_view_opens_a_saved_run_in_the_viewer(runner, tmp_path, monkeypatch):
    result, out = _run(runner, tmp_path, "--stop", "0.1")
    assert result.exit_code == 0, result.output
    called = tmp_path / "called.txt"
    _fake_rerun(tmp_path, monkeypatch, f'echo "$@" > {called}')
    viewed = runner.invoke(main, ["view", str(out)])
    assert viewed.exit_code == 0, viewed.output  # once the viewer has ended
    assert called.read_text().strip() == str(out / "run.rrd")
    missing = runner.invoke(main, ["view", str(tmp_path / "nowhere")])
    assert missing.exit_code == 2 and "no run.rrd there" in missing.output


def test_view_refuses_a_corrupt_recording_and_reports_a_failing_viewer(runner, tmp_path,
                                                                       monkeypatch):
    result, out = _run(runner, tmp_path, "--stop", "0.1")
    assert result.exit_code == 0, result.output
    called = tmp_path / "called.txt"
    _fake_rerun(tmp_path, monkeypatch, f"touch {called}\necho 'INFO starting' >&2\n"
                "echo 'Error: neither WAYLAND_DISPLAY nor DISPLAY is set.' >&2\nexit 3")
    failed = runner.invoke(main, ["view", str(out)])
    assert failed.exit_code == 1
    assert ("the Rerun viewer exited with status 3: Error: neither WAYLAND_DISPLAY nor "
            "DISPLAY is set.") in failed.output
    called.unlink()
    recording = (out / "run.rrd").read_bytes()
    for name, data in (("truncated.rrd", recording[:len(recording) // 2]),
                       ("text.rrd", b"not a recording\n" * 10)):
        (tmp_path / name).write_bytes(data)
        corrupt = runner.invoke(main, ["view", str(tmp_path / name)])
        assert corrupt.exit_code == 2, corrupt.output
        assert "is not a readable Rerun recording" in corrupt.output
        assert not called.exists()  # the viewer was never started


def test_help_lists_every_command_though_most_load_when_used():
    """``--help`` names each command; a ``cosim run`` imports none of the others' modules."""
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    for command in ("cosim", "export", "fmus", "paper", "plant", "plot", "robustness",
                    "sweep", "view"):
        assert f"\n  {command} " in result.output
    probe = ("import sys; from flexlink.cli import main; "
             "main(['cosim', 'run', '--help'], standalone_mode=False); "
             "print(' '.join(sorted(m for m in sys.modules if m.startswith('flexlink.cli_') "
             "or m in ('flexlink.robustness', 'importlib.metadata'))))")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True).stdout.split("\n")[-2].split()
    assert loaded == ["flexlink.cli_cosim", "flexlink.cli_scenario"]
