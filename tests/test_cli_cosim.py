"""``flexlink cosim run`` as a careless or hostile user meets it: every run leaves one
consistent folder, every bad input a clear exit 2 (issue 10's table, row by row)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

FLEXLINK = [sys.executable, "-m", "flexlink"]


def _env(fmu_cache, **extra):
    return {**os.environ, "FLEXLINK_CACHE": str(fmu_cache), **extra}


def _cosim(fmu_cache, out, *args, timeout=300, **env):
    return subprocess.run([*FLEXLINK, "cosim", "run", "--out", str(out), *args],
                          capture_output=True, text=True, env=_env(fmu_cache, **env),
                          timeout=timeout)


def _start(fmu_cache, out, *args, **env):
    return subprocess.Popen([*FLEXLINK, "cosim", "run", "--out", str(out), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(fmu_cache, **env))


def _wait_for_rows(out: Path, rows: int = 50, timeout: float = 120) -> None:
    """Until the running job (in its staging folder) has written ``rows`` rows."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for csv in out.parent.glob(f".{out.name}.partial-*/results.csv"):
            if csv.stat().st_size > rows * 400:
                return
        time.sleep(0.05)
    raise AssertionError("the run did not start writing")


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text(),
                      parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))


def _rows(out: Path) -> tuple[list[str], np.ndarray]:
    lines = (out / "results.csv").read_text().splitlines()
    header = lines[0].split(",")
    data = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    return header, data.reshape(-1, len(header))


def _assert_one_consistent_run(out: Path, status: str) -> dict:
    """Every file of the folder from one run: summary last and strict, CSV rows whole
    and up to the summary's final time, no debris of this run beside it."""
    summary = _summary(out)
    assert summary["status"] == status
    header, data = _rows(out)
    assert header[0] == '"time"'
    if summary["final_time"] is None:
        assert len(data) == 0
    else:
        assert data[-1, 0] == pytest.approx(summary["final_time"])
        assert np.all(np.isfinite(data))
    assert f"step = {summary['step']!r}" in (out / "config.toml").read_text()
    assert not list(out.parent.glob(f".{out.name}.partial-*"))
    return summary


# -------------------------------------------------------------- 2, 3: kill, rerun
def test_a_killed_run_leaves_the_previous_folder_intact(fmu_cache, tmp_path):
    out = tmp_path / "d"
    first = _cosim(fmu_cache, out, "--stop", "0.2")
    assert first.returncode == 0, first.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = _start(fmu_cache, out, "--stop", "60", "--param", "controller.F3=9")
    _wait_for_rows(out)
    proc.kill()
    proc.wait(timeout=60)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert "F3 = 9" not in (out / "config.toml").read_text()
    assert list(tmp_path.glob(".d.partial-*"))  # the killed run's debris, named as such
    again = _cosim(fmu_cache, out, "--stop", "0.1", "--rerun", "off")
    assert again.returncode == 0, again.stderr
    _assert_one_consistent_run(out, "complete")  # and the debris is gone


def test_a_new_run_replaces_every_file_of_the_previous_one(fmu_cache, tmp_path):
    out = tmp_path / "d"
    assert _cosim(fmu_cache, out, "--stop", "0.1").returncode == 0
    assert (out / "run.rrd").exists()
    second = _cosim(fmu_cache, out, "--stop", "0.1", "--rerun", "off", "--controller", "csmc")
    assert second.returncode == 0, second.stderr
    assert not (out / "run.rrd").exists()  # flexlink view cannot open the wrong run
    assert 'fmu = "csmc"' in (out / "config.toml").read_text()
    _assert_one_consistent_run(out, "complete")


# ------------------------------------------------------------ 4, 5: signals
@pytest.mark.parametrize(("signum", "code", "status"), [
    (signal.SIGTERM, 143, "terminated"),
    (signal.SIGHUP, 129, "terminated"),
    (signal.SIGINT, 130, "interrupted"),
])
def test_a_signal_mid_run_writes_the_partial_run(fmu_cache, tmp_path, signum, code, status):
    out = tmp_path / "d"
    proc = _start(fmu_cache, out, "--stop", "60")
    _wait_for_rows(out)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    summary = _assert_one_consistent_run(out, status)
    assert summary["signal"] == signal.Signals(signum).name
    assert 0 < summary["final_time"] < 60
    assert (out / "run.rrd").stat().st_size > 0


def test_ctrl_c_while_the_fmus_load_is_a_clean_interrupted_run(fmu_cache, tmp_path):
    out = tmp_path / "d"
    # 60 s: the signal meets the start-up or the first steps, never a finished run (the
    # default job's 5 s take about the 0.3 s waited here, start-up included)
    proc = _start(fmu_cache, out, "--stop", "60", "--rerun", "off")
    time.sleep(0.3)  # imports and FMU loading
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Aborted" not in stderr and "Traceback" not in stderr
    summary = _assert_one_consistent_run(out, "interrupted")
    assert summary["final_time"] is None or summary["final_time"] < 60


def test_a_second_signal_does_not_cut_the_results(fmu_cache, tmp_path):
    out = tmp_path / "d"
    proc = _start(fmu_cache, out, "--stop", "60")
    _wait_for_rows(out)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    _assert_one_consistent_run(out, "interrupted")


def test_a_terminal_ctrl_c_keeps_the_recording(fmu_cache, tmp_path):
    """The terminal sends SIGINT to its whole foreground process group: the run and
    (but for its own session) the recording process."""
    import rerun.chunk as rc

    out = tmp_path / "d"
    proc = subprocess.Popen([*FLEXLINK, "cosim", "run", "--out", str(out), "--stop", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(fmu_cache), start_new_session=True)  # a terminal's group
    _wait_for_rows(out)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Rerun recording failed" not in stderr and "Warning" not in stderr
    summary = _assert_one_consistent_run(out, "interrupted")
    last = 0.0
    for chunk in rc.RrdReader(out / "run.rrd").stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/plant/theta" and "Scalars:scalars" in batch.schema.names:
            last = max(last, batch.column("time").cast("int64").to_numpy().max() / 1e9)
    assert last == pytest.approx(summary["final_time"], abs=1e-6)  # every row recorded


def _frozen_after_handshake() -> tuple[socket.socket, int]:
    """A listener that answers the HTTP/2 preface with SETTINGS, then never reads."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    held = []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)
            conn.recv(65536)
            conn.sendall(bytes([0, 0, 0, 4, 0, 0, 0, 0, 0]))

    threading.Thread(target=serve, daemon=True).start()
    return server, server.getsockname()[1]


def test_a_signal_cuts_the_wait_for_a_viewer_that_stopped_reading(fmu_cache, tmp_path):
    from flexlink.orchestrator.rerun_sink import CLOSE_TIMEOUT

    server, port = _frozen_after_handshake()
    out = tmp_path / "d"
    started = time.monotonic()
    proc = _start(fmu_cache, out, "--stop", "0.2", "--rerun",
                  f"connect=rerun+http://127.0.0.1:{port}/proxy")
    deadline = time.monotonic() + 60
    while not list(out.parent.glob(".d.partial-*/results.csv")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.5)  # the 0.2 s run is over: the run waits for the recording
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    waited = time.monotonic() - started
    server.close()
    assert "the Rerun recording was cut short by SIGINT" in stderr
    assert waited < CLOSE_TIMEOUT
    _assert_one_consistent_run(out, "complete")


# ---------------------------------------------------------------- 6: concurrency
def test_two_runs_into_one_folder_the_second_is_refused(fmu_cache, tmp_path):
    out = tmp_path / "d"
    first = _start(fmu_cache, out, "--stop", "60", "--rerun", "off")
    try:
        _wait_for_rows(out)
        second = _cosim(fmu_cache, out, "--stop", "0.1")
        assert second.returncode == 2
        assert f"another flexlink run (process {first.pid}) is writing into it" in second.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=120)
    assert first.returncode == 143
    _assert_one_consistent_run(out, "terminated")


# --------------------------------------------------------------- 8, 14: sizes, steps
@pytest.mark.parametrize(("args", "fragments"), [
    (["--step", "1e-12"], ["--step 1e-12: must be at least 1e-07 s"]),
    (["--step", "1e-9"], ["--step 1e-09: must be at least 1e-07 s"]),
    (["--stop", "1e9"], ["--stop 1000000000.0 with step = 0.001: 1e+12 communication "
                          "points, above the 1e+09 an experiment may have"]),
    (["--stop", "1e5"], ["100,000,001 communication points", "above --max-output 2 GB"]),
    (["--stop", "2e4"], ["20,000,001 communication points"]),
    (["--stop", "10", "--max-output", "1e5"], ["above --max-output 100 KB"]),
])
def test_sizes_and_steps_are_checked_before_anything_runs(fmu_cache, tmp_path, args,
                                                          fragments):
    out = tmp_path / "d"
    proc = _cosim(fmu_cache, out, *args, timeout=60)
    assert proc.returncode == 2, proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


# -------------------------------------------------------------- 9: bad configs
@pytest.mark.parametrize(("content", "fragment"), [
    (b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe binary", "is not UTF-8 text"),
    (b"experiment = [1, 2]\n", "experiment = [1, 2]: must be a table"),
    (b"[experiment]\nstop = " + b"9" * 5000 + b"\n", "a value cannot be read"),
    (b"[experiment]\nstop = " + b"9" * 400 + b"\n", "an integer of 400 digits"),
    (b'instances = "plant"\n', "instances = 'plant': must be a table"),
    (b'connections = 3\n[instances.p]\nfmu = "plant"\n', "connections = 3: must be an array"),
    (b'[instances."my ctrl"]\nfmu = "fsmc"\n', "an instance name must be an identifier"),
])
def test_a_bad_config_is_a_clear_exit_2(fmu_cache, tmp_path, content, fragment):
    config = tmp_path / "system.toml"
    config.write_bytes(content)
    proc = _cosim(fmu_cache, tmp_path / "d", "--config", str(config), timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr) < 3000


def test_a_huge_param_value_is_a_clear_exit_2(fmu_cache, tmp_path):
    proc = _cosim(fmu_cache, tmp_path / "d", "--param", "plant.payload_mass=" + "7" * 5000,
                  timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "plant.payload_mass=<5000 characters>: the value cannot be read" in proc.stderr


# ------------------------------------------------------ 10: unusable environment
def test_an_out_below_a_file_is_a_clear_exit_2(fmu_cache, tmp_path):
    (tmp_path / "file").write_text("x")
    proc = _cosim(fmu_cache, tmp_path / "file" / "d", "--stop", "0.1", timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "--out" in proc.stderr and "cannot be written" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_file_size_limit_keeps_the_previous_run(fmu_cache, tmp_path):
    out = tmp_path / "d"
    assert _cosim(fmu_cache, out, "--stop", "0.1", "--rerun", "off").returncode == 0
    before = (out / "summary.json").read_bytes()
    proc = subprocess.run(
        ["bash", "-c", 'ulimit -f 200; exec "$@"', "sh", *FLEXLINK, "cosim", "run",
         "--out", str(out), "--rerun", "off"],
        capture_output=True, text=True, env=_env(fmu_cache), timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "could not write the results" in proc.stderr
    assert f"the previous results in {out} are unchanged" in proc.stderr
    assert (out / "summary.json").read_bytes() == before
    assert not list(tmp_path.glob(".d.partial-*"))


def test_a_cache_that_is_a_file_is_a_clear_exit_1(fmu_cache, tmp_path):
    (tmp_path / "cache").write_text("not a folder")
    proc = subprocess.run([*FLEXLINK, "cosim", "run", "--out", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "FLEXLINK_CACHE": str(tmp_path / "cache")})
    assert proc.returncode == 1, proc.stderr
    assert "set FLEXLINK_CACHE to a writable folder" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_no_c_compiler_says_what_to_install(tmp_path):
    bindir = tmp_path / "bin"
    bindir.mkdir()
    (bindir / "python").symlink_to(sys.executable)
    proc = subprocess.run([*FLEXLINK, "cosim", "run", "--out", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "FLEXLINK_CACHE": str(tmp_path / "cache"),
                               "PATH": str(bindir)})
    assert proc.returncode == 1, proc.stderr
    assert "needs a C compiler (cc)" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(("url", "fragment"), [
    ("rerun+http://[::1", "not a URL"),
    ("rerun+http://127.0.0.1:99999/proxy", "not a URL"),
    ("ftp://viewer", "expected rerun+http://HOST:PORT/proxy"),
])
def test_a_bad_viewer_url_is_a_clear_exit_2(fmu_cache, tmp_path, url, fragment):
    proc = _cosim(fmu_cache, tmp_path / "d", "--rerun", f"connect={url}", timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr and "Traceback" not in proc.stderr


# ----------------------------------------------------------- 1: a frozen viewer
def test_a_frozen_viewer_never_blocks_the_run(fmu_cache, tmp_path):
    """A listener that accepts TCP and never answers stands in for a frozen viewer."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    held = []
    threading.Thread(target=lambda: held.extend(server.accept() for _ in range(8)),
                     daemon=True).start()
    out = tmp_path / "d"
    started = time.monotonic()
    proc = _cosim(fmu_cache, out, "--stop", "0.2",
                  "--rerun", f"connect=rerun+http://127.0.0.1:{port}/proxy", timeout=60)
    assert time.monotonic() - started < 30
    assert proc.returncode == 0, proc.stderr
    assert "Warning: no Rerun viewer listening" in proc.stderr
    _assert_one_consistent_run(out, "complete")
    server.close()


# ------------------------------------------------------- 12, 13, 15: leftovers, JSON
def test_a_run_leaves_nothing_in_the_temp_dir(fmu_cache, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = _cosim(fmu_cache, tmp_path / "d", "--stop", "0.1", TMPDIR=str(tmp))
    assert proc.returncode == 0, proc.stderr
    assert list(tmp.iterdir()) == []


def test_the_summary_is_strict_json_with_the_reason_for_missing_values(fmu_cache, tmp_path):
    out = tmp_path / "d"
    # the hub starts beyond the (tiny, negative) set-point: an infinite overshoot in %
    proc = _cosim(fmu_cache, out, "--stop", "0.1", "--theta-d", "-1e-310", "--json",
                  "--param", "plant.theta_start=-0.001", "--rerun", "off")
    assert proc.returncode in (0, 2), proc.stderr
    if proc.returncode == 2:  # a set-point the controller refuses, named
        assert "theta_d" in proc.stderr and "Traceback" not in proc.stderr
    else:
        summary = json.loads(proc.stdout, parse_constant=lambda c: pytest.fail(c))
        assert summary["overshoot"] is None
        assert summary["non_finite"]["overshoot"] == "inf"
        assert _summary(out)["non_finite"] == summary["non_finite"]


def test_a_failure_at_initialization_says_so(fmu_cache, tmp_path):
    out = tmp_path / "d"
    proc = _cosim(fmu_cache, out, "--param", "observer.theta_hat_start=100", "--rerun", "off")
    assert proc.returncode == 1, proc.stderr
    assert "no communication point was reached" in proc.stderr
    assert "partial results up to t = None" not in proc.stderr
    assert "n/a (no points after 0.1 s)" in proc.stdout
    _assert_one_consistent_run(out, "failed")


# ------------------------------------------------------- 7, 14: parameter values
def test_every_bad_parameter_is_named_at_once_and_the_previous_run_stays(fmu_cache, tmp_path):
    out = tmp_path / "d"
    assert _cosim(fmu_cache, out, "--stop", "0.1", "--rerun", "off").returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = _cosim(fmu_cache, out, "--param", "plant.payload_mass=-3.4",
                  "--param", "plant.youngs_modulus=0", "--param", "plant.n_modes=3",
                  "--param", "controller.theta_d=0", "--param", "plant.q1_start=nan",
                  timeout=120)
    assert proc.returncode == 2, proc.stderr
    for line in ("plant.payload_mass = -3.4: must be > 0",
                 "plant.youngs_modulus = 0.0: must be > 0",
                 "plant.n_modes = 3: must be in [1, 2]",
                 "plant.q1_start = nan: not finite",
                 "controller.theta_d = 0.0: must not be 0"):
        assert line in proc.stderr
    # (after the warning that E = 0 is outside the design envelope)
    assert [line for line in proc.stderr.splitlines() if line.startswith("Error")] == [
        "Error: 5 problems:"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("args", [["--theta-d", "0"], ["--param", "controller.theta_d=0"]])
def test_a_zero_set_point_is_exit_2_whichever_way_it_is_given(fmu_cache, tmp_path, args):
    proc = _cosim(fmu_cache, tmp_path / "d", *args, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "theta_d" in proc.stderr and "0" in proc.stderr


def test_a_step_beyond_the_observer_design_is_exit_2_naming_the_step(fmu_cache, tmp_path):
    """The step sets the observer's communication_step: the refusal names --step (the
    option the user typed), the value it binds and the observer's allowed range."""
    proc = _cosim(fmu_cache, tmp_path / "d", "--step", "0.01", timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == ("Error: --step 0.01: it sets observer.communication_step = 0.01, "
                           "which must be in [0, 0.0078]\n")
    # a value the user gave by name is still reported under its own name
    proc = _cosim(fmu_cache, tmp_path / "d", "--param", "observer.communication_step=0.01",
                  timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Error: observer.communication_step = 0.01: must be in [0, 0.0078]" in proc.stderr


# ------------------------------------------------------------- say what ran
def test_the_summary_says_what_ran_and_every_parameter_an_option_bound(fmu_cache, tmp_path):
    """--master jacobi binds its validated set (the observer's Kalman kind under the paper
    design, which sets no observer kind; the set's prediction switches are for a loop
    without the time stamps, which the preset wires) and the step binds the observer's
    communication_step: the printed summary opens with the header and one line per
    binding; --json and summary.json hold the same."""
    from flexlink.orchestrator.parameter_sets import validated_set

    out = tmp_path / "d"
    proc = _cosim(fmu_cache, out, "--master", "jacobi", "--design", "paper", "--stop", "0.05",
                  "--rerun", "off")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == ("ran: controller fsmc, states observer, plant modes 2, sensor ideal, "
                        "observer kalman, design paper, master jacobi, step 0.001 s")
    jacobi = validated_set("jacobi", 1e-3).parameters
    expected = {f"{role}.{k}": v for role, values in jacobi.items() for k, v in values.items()}
    assert expected == {"observer.kind": "kalman"}
    # and the Kalman model's modes, told the controller on its estimates
    expected["controller.state_model_modes"] = 2
    bound = [line for line in lines[1:] if line.endswith("(from --master jacobi)")]
    assert [" ".join(line.split()) for line in bound] == [
        'observer.kind = "kalman" (from --master jacobi)',
        "controller.state_model_modes = 2 (from --master jacobi)"]
    assert ("observer.communication_step = 0.001 (from the default step 0.001 s)"
            in [" ".join(line.split()) for line in lines])
    assert lines[4].startswith("2 % settling time")  # header + 3 bindings, then the metrics

    summary = _summary(out)
    assert {k: summary[k] for k in ("controller", "states", "plant_modes", "sensor",
                                    "observer_kind", "master", "step")} == {
        "controller": "fsmc", "states": "observer", "plant_modes": 2, "sensor": "ideal",
        "observer_kind": "kalman", "master": "jacobi", "step": 0.001}
    assert {b["parameter"]: b["value"] for b in summary["implicit_parameters"]
            if b["bound_by"] == "--master jacobi"} == expected
    proc = _cosim(fmu_cache, out, "--master", "jacobi", "--design", "paper", "--stop", "0.05",
                  "--rerun", "off", "--json")
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    assert printed["implicit_parameters"] == summary["implicit_parameters"]
    assert printed["observer_kind"] == "kalman"


def test_an_encoder_switches_the_observer_to_kalman_and_says_so(fmu_cache, tmp_path):
    """--sensor encoder binds the Kalman kind and the encoder's measurement model (its
    count angle 2 pi / 4096 at the encoder's default 4096 counts)."""
    import math

    out = tmp_path / "d"
    proc = _cosim(fmu_cache, out, "--sensor", "encoder", "--step", "0.0005", "--stop", "0.02",
                  "--controller", "csmc", "--states", "true", "--plant-modes", "1",
                  "--rerun", "off")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == ("ran: controller csmc, states true, plant modes 1, sensor encoder, "
                        "observer kalman, design paper, master gauss-seidel, step 0.0005 s")
    assert '  observer.kind = "kalman"' in lines[1] and lines[1].endswith(
        "(from --sensor encoder)")
    bound = {b["parameter"]: (b["value"], b["bound_by"])
             for b in _summary(out)["implicit_parameters"]}
    assert bound == {
        "observer.kind": ("kalman", "--sensor encoder"),
        "observer.communication_step": (0.0005, "--step 0.0005"),
        "observer.measurement_resolution": (pytest.approx(2 * math.pi / 4096, rel=1e-15),
                                            "--sensor encoder"),
        "observer.measurement_noise_std": (0.0, "--sensor encoder"),
    }


@pytest.mark.parametrize(("args", "verdict", "printed"), [
    # the default loop settles at about 2.7 s: at 0.5 s it is on its way
    (["--stop", "0.5"], "too short to tell",
     "n/a: too short to tell (the run ends at 0.5 s, before 3.5 s)"),
    # the controller switched on 10 ms before the end of a 3.6 s run: the arm has not moved
    (["--stop", "3.6", "--param", "controller.t_on=3.59"], "never settled",
     "n/a: never settled (outside the 2 % band at the end, 3.6 s)"),
])
def test_a_missing_settling_time_says_why(fmu_cache, tmp_path, args, verdict, printed):
    out = tmp_path / "d"
    proc = _cosim(fmu_cache, out, *args, "--states", "true", "--rerun", "off")
    assert proc.returncode == 0, proc.stderr
    assert f"2 % settling time                  {printed}" in proc.stdout.splitlines()
    summary = _summary(out)
    assert summary["settling_time"] is None and summary["settling"] == verdict
