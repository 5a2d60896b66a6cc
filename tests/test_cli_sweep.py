"""``flexlink sweep`` end to end: a real LocalCluster of two worker processes, and a
separately started ``dask scheduler`` + ``dask worker`` reached through --scheduler.

Every row must equal the same point run alone with ``flexlink cosim run`` (metrics bit
for bit, the kept run folder byte for byte), a diverging point is a ``failed`` row while
the others complete, ``--resume`` runs nothing the second time, and a bad spec exits 2
before any worker starts."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexlink.cli import main
from tests.orchestrator.listeners import closed_port, dask_processes, http_server, listener

FLEXLINK = [sys.executable, "-m", "flexlink"]
#: 6 points: both plants x three switching gains; F3 = 1e4 drives the paper design's
#: observer out of its bounds (``failed`` at about 0.035 s), the others complete.
SWEEP = ["--stop", "0.3", "--design", "paper", "--grid", "plant_modes=1,2",
         "--grid", "controller.F3=7.5,12.5,1e4"]
METRICS = ("settling_time", "overshoot", "max_abs_tip_deflection", "max_abs_torque",
           "final_time", "theta_d", "step", "stop", "master")


def _env(fmu_cache):
    return {**os.environ, "FLEXLINK_CACHE": str(fmu_cache)}


def _sweep(fmu_cache, out, *args, timeout=600):
    started = time.perf_counter()
    proc = subprocess.run([*FLEXLINK, "sweep", *SWEEP, "--out", str(out), *args],
                          capture_output=True, text=True, env=_env(fmu_cache), timeout=timeout)
    return proc, time.perf_counter() - started


def _rows(out: Path) -> list[dict]:
    with open(out / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _number(text: str):
    return None if text == "" else float(text) if text[0].isdigit() or text[0] == "-" else text


@pytest.fixture(scope="module")
def local(fmu_cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "sweep"
    proc, seconds = _sweep(fmu_cache, out, "--workers", "2", "--keep-runs")
    assert proc.returncode == 0, proc.stderr
    print(f"local sweep of 6 points: {seconds:.1f} s")
    return out, proc


def test_every_row_equals_the_point_run_alone_with_cosim_run(local, fmu_cache, tmp_path,
                                                             monkeypatch):
    out, _ = local
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    runner = CliRunner()
    rows = _rows(out)
    assert [r["point"] for r in rows] == ["0", "1", "2", "3", "4", "5"]
    for row in rows:
        alone = tmp_path / f"alone-{row['point']}"
        result = runner.invoke(main, [
            "cosim", "run", "--stop", "0.3", "--design", "paper", "--plant-modes",
            row["plant_modes"],
            "--param", f"controller.F3={row['controller.F3']}", "--rerun", "off", "--json",
            "--out", str(alone)])
        summary = json.loads(result.stdout.splitlines()[0])
        assert summary["status"] == row["status"]
        for key in METRICS:
            assert _number(row[key]) == summary[key], (row["point"], key)
        for state, value in (summary["max_abs_estimation_error"] or {}).items():
            assert _number(row[f"max_abs_estimation_error.{state}"]) == value
        kept = out / "runs" / f"point-{int(row['point']):04d}"
        for name in ("results.csv", "config.toml"):
            assert (kept / name).read_bytes() == (alone / name).read_bytes(), name
        kept_summary = json.loads((kept / "summary.json").read_text())
        assert {k: kept_summary[k] for k in METRICS} == {k: summary[k] for k in METRICS}


def test_a_diverging_point_is_a_failed_row_and_the_others_complete(local):
    out, proc = local
    rows = _rows(out)
    assert [(r["controller.F3"], r["status"]) for r in rows] == [
        ("7.5", "complete"), ("12.5", "complete"), ("10000.0", "failed")] * 2
    for row in rows:
        if row["status"] == "failed":
            assert "observer diverged" in row["error"] and float(row["final_time"]) < 0.1
        else:
            assert row["error"] == "" and float(row["final_time"]) == 0.3
    record = json.loads((out / "sweep.json").read_text())
    assert record["status"] == "complete"
    assert record["totals"]["complete"] == 4 and record["totals"]["failed"] == 2
    assert "6 points: 4 complete, 2 failed" in proc.stdout


def test_the_points_ran_on_two_worker_processes_that_reuse_their_instances(local):
    out, _ = local
    rows = _rows(out)
    record = json.loads((out / "sweep.json").read_text())
    workers = {r["worker"] for r in rows}
    assert len(workers) == 2 and str(os.getpid()) not in {w.split(":")[1] for w in workers}
    instances = record["totals"]["fmu_instances"]
    assert instances["reused"] + instances["instantiated"] == 3 * 6
    assert instances["reused"] >= 1
    assert record["environment"]["cluster"].startswith("local: 2 worker processes")
    assert set(record["environment"]["fmus"]) == {"plant", "observer", "fsmc"}


def test_resume_runs_nothing_the_second_time(local, fmu_cache, tmp_path):
    out = tmp_path / "again"
    shutil.copytree(local[0], out)
    before = (out / "sweep.csv").read_bytes()
    proc, seconds = _sweep(fmu_cache, out, "--keep-runs", "--resume", "--json")
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    assert record["totals"]["run"] == 0 and record["totals"]["resumed"] == 6
    assert record["environment"]["cluster"] == "none (nothing to run)"
    assert (out / "sweep.csv").read_bytes() == before
    assert sorted(p.name for p in (out / "runs").iterdir()) == [
        f"point-{i:04d}" for i in range(6)]
    # Another spec in the same folder is not resumed from it.
    other = subprocess.run([*FLEXLINK, "sweep", "--stop", "0.3", "--grid", "plant_modes=1",
                            "--out", str(out), "--resume"], capture_output=True, text=True,
                           env=_env(fmu_cache), timeout=300)
    assert other.returncode == 2 and "holds another sweep" in other.stderr
    assert (out / "sweep.csv").read_bytes() == before


def test_a_bad_spec_exits_2_with_every_problem_before_any_worker_starts(fmu_cache, tmp_path,
                                                                        monkeypatch):
    from flexlink.orchestrator.sweep import engine

    def no_cluster(*args, **kwargs):
        raise AssertionError("a worker was started for a bad spec")

    monkeypatch.setattr(engine, "dask_client", no_cluster)
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    out = tmp_path / "bad"
    result = CliRunner().invoke(main, [
        "sweep", "--stop", "0.3", "--grid", "plant.payload_mass=1:2:0", "--grid", "foo=1,2",
        "--grid", "controller=csmc,pid", "--workers", "0", "--out", str(out)])
    assert result.exit_code == 2
    for fragment in ("the range's count 0 must be a whole number >= 1",
                     "unknown name 'foo'", "'pid' not allowed; allowed: csmc, fsmc",
                     "--workers 0: must be at least 1", "4 problems"):
        assert fragment in result.output
    result = CliRunner().invoke(main, [
        "sweep", "--stop", "0.3", "--grid", "plant.n_modes=1,2.5,3", "--grid", "plant.nope=1",
        "--grid", "ctrl.F3=1,2", "--grid", "plant.payload_mass=-1,3.4", "--out", str(out)])
    assert result.exit_code == 2
    # The FMUs' declared ranges (model description min/max and their own checks).
    for fragment in ("plant.n_modes = 2.5: plant declares it Integer, got float",
                     "plant.n_modes = 3: must be in [1, 2]",
                     "plant.payload_mass = -1.0: must be > 0",
                     "plant.nope: not a parameter of plant",
                     "--grid ctrl.F3: unknown instance 'ctrl'"):
        assert fragment in result.output
    assert not out.exists()


@pytest.fixture
def dask_cluster(fmu_cache, tmp_path):
    """A ``dask scheduler`` and a ``dask worker`` (two processes, one thread each), started
    as separate processes on localhost and stopped at the end."""
    address_file = tmp_path / "scheduler.json"
    env = _env(fmu_cache)
    started = []
    try:
        started.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(address_file)],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        deadline = time.monotonic() + 120
        while not address_file.is_file() or not address_file.read_text().strip():
            assert time.monotonic() < deadline, "the scheduler did not start"
            assert started[0].poll() is None, "the scheduler exited"
            time.sleep(0.1)
        address = json.loads(address_file.read_text())["address"]
        started.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", address, "--nworkers", "2",
             "--nthreads", "1", "--no-dashboard"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        yield address, started
    finally:
        for proc in reversed(started):  # the worker first: it says goodbye to the scheduler
            proc.send_signal(signal.SIGINT)  # what a user's Ctrl-C does: a quick, clean close
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_the_same_sweep_through_a_separately_started_scheduler(local, dask_cluster, fmu_cache,
                                                               tmp_path):
    address, processes = dask_cluster
    out = tmp_path / "remote"
    proc, seconds = _sweep(fmu_cache, out, "--scheduler", address)
    assert proc.returncode == 0, proc.stderr
    print(f"sweep of 6 points on the separate cluster: {seconds:.1f} s")
    record = json.loads((out / "sweep.json").read_text())
    assert record["environment"]["cluster"] == f"scheduler {address}"
    remote, here = _rows(out), _rows(local[0])
    columns = ["point", "plant_modes", "controller.F3", *METRICS, "status", "error",
               *(c for c in here[0] if c.startswith("max_abs_estimation_error."))]
    assert [{c: r[c] for c in columns} for r in remote] == \
        [{c: r[c] for c in columns} for r in here]
    assert {r["worker"] for r in remote}.isdisjoint({r["worker"] for r in here})
    assert all(p.poll() is None for p in processes)  # the cluster outlives the sweep


def test_ctrl_c_stops_cleanly_with_the_rows_so_far_and_resume_finishes(fmu_cache, tmp_path):
    """Ctrl-C reaches the terminal's whole process group: the local workers must not die
    with tracebacks, the sweep writes the rows so far (exit 130), --resume runs the rest."""
    out = tmp_path / "stopped"
    args = [*FLEXLINK, "sweep", "--stop", "3", "--grid", "plant.payload_mass=3:5:6",
            "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(fmu_cache), start_new_session=True)
    deadline = time.monotonic() + 300
    staged = None
    while time.monotonic() < deadline:
        staged = next(iter(tmp_path.glob(".stopped.partial-*/sweep.csv")), None)
        if staged is not None and len(staged.read_text().splitlines()) >= 2:  # a row is in
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("no point finished")
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    record = json.loads((out / "sweep.json").read_text())
    rows = _rows(out)
    assert record["status"] == "interrupted" and record["signal"] == "SIGINT"
    assert 1 <= len(rows) < 6 and record["totals"]["not_run"] == 6 - len(rows)
    assert all(r["status"] == "complete" for r in rows)
    assert not list(tmp_path.glob(".stopped.partial-*"))
    again = subprocess.run([*args, "--resume"], capture_output=True, text=True,
                           env=_env(fmu_cache), timeout=600)
    assert again.returncode == 0, again.stderr
    record = json.loads((out / "sweep.json").read_text())
    assert record["totals"]["resumed"] == len(rows) and record["totals"]["run"] == 6 - len(rows)
    assert [r["point"] for r in _rows(out)] == [str(i) for i in range(6)]


def _line_within(stream, seconds: float) -> str:
    """The next line of ``stream``, or ``""`` if none comes within ``seconds``."""
    import queue
    import threading

    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: lines.put(stream.readline()), daemon=True).start()
    try:
        return lines.get(timeout=seconds)
    except queue.Empty:
        return ""


def _limited_memory():
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, 2 * 2**30))


@pytest.mark.parametrize("args, fragment", [
    (["--grid", "plant.payload_mass=1:2:3", "--samples", str(10**12)],
     "--samples 1000000000000: draws 1,000,000,000,000 points, above the bound of 100,000 "
     "(--max-points 1000000000000 raises it"),
    (["--grid", "plant.payload_mass=1:2:1000", "--grid", "controller.F3=1:2:1000"],
     "makes 1,000,000 points, above the bound of 100,000 (--max-points 1000000 raises it"),
    (["--grid", "plant.payload_mass=1:2:3", "--max-points", "0"],
     "--max-points 0: must be at least 1"),
])
def test_a_sweep_above_the_point_bound_is_refused_at_once(fmu_cache, tmp_path, args, fragment):
    """Refused before a point is drawn: in the time of the start-up, within 2 GB of address
    space (today's check ran for minutes and to gigabytes)."""
    out = tmp_path / "big"
    started = time.perf_counter()
    proc = subprocess.run([*FLEXLINK, "sweep", *args, "--out", str(out), "--dry-run"],
                          capture_output=True, text=True, env=_env(fmu_cache), timeout=60,
                          preexec_fn=_limited_memory)
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr
    assert time.perf_counter() - started < 30
    assert not out.exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_points_are_checked_stops_at_once_writing_nothing(
        all_fmus, fmu_cache, tmp_path, signum):
    out = tmp_path / "planned"
    proc = subprocess.Popen([*FLEXLINK, "sweep", "--stop", "0.1", "--grid",
                             "plant.payload_mass=1:2:30000", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(fmu_cache))
    try:
        first = _line_within(proc.stderr, 60)  # said before the first point is checked
        assert first == "checking 30,000 points before anything runs\n"
        time.sleep(1.0)  # well into the checks (about 15 s of them)
        assert proc.poll() is None
        proc.send_signal(signum)
        sent = time.perf_counter()
        code = proc.wait(timeout=10)
        seconds = time.perf_counter() - sent
        stderr = proc.stderr.read()
    finally:
        proc.kill()
        proc.communicate()
    assert code == 128 + signum, stderr
    assert seconds < 1.0, seconds
    assert f"{signal.Signals(signum).name} while checking the points (" in stderr
    assert "of 30,000 checked): nothing was run or written" in stderr
    assert not out.exists() and not list(tmp_path.iterdir())


# ------------------------------------------------------------------ --scheduler
_POINTS = ["--stop", "0.1", "--grid", "plant.payload_mass=3,4"]


def _scheduler_sweep(fmu_cache, out, address, *args, timeout=120):
    started = time.perf_counter()
    proc = subprocess.run([*FLEXLINK, "sweep", *_POINTS, "--out", str(out), "--scheduler",
                           address, *args], capture_output=True, text=True,
                          env=_env(fmu_cache), timeout=timeout)
    return proc, time.perf_counter() - started


@pytest.mark.parametrize("kind, fragment", [
    ("closed", "nothing listens there (connection refused)"),
    ("silent", "accepted the connection but sent no Dask handshake within 1 s "
               "(--connect-timeout): not a Dask scheduler, or a frozen one"),
    ("junk", "what answers there is not a Dask scheduler"),
    ("http", "what answers there is not a Dask scheduler"),
])
def test_an_address_without_a_dask_scheduler_is_exit_2_naming_it(all_fmus, fmu_cache, tmp_path,
                                                                   kind, fragment):
    """Before: a closed port cost Dask's 10 s of retries, a silent listener hung, an HTTP
    port was 'unexpected error (MemoryError: Unable to allocate 3.07 EiB)'."""
    out = tmp_path / "sweep"
    if kind == "closed":
        proc, seconds = _scheduler_sweep(fmu_cache, out, closed_port())
    elif kind == "http":
        with http_server() as address:
            proc, seconds = _scheduler_sweep(fmu_cache, out, address)
    else:
        answer = None if kind == "silent" else b"HTTP/1.1 400 Bad Request\r\n\r\n"
        with listener(answer) as (address, _):
            proc, seconds = _scheduler_sweep(fmu_cache, out, address, "--connect-timeout", "1")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("Error: --scheduler tcp://127.0.0.1:")
    assert fragment in proc.stderr and f"; {out} is unchanged" in proc.stderr
    assert seconds < 60, seconds  # the silent listener hung (the bounds: test_sweep_cluster)
    assert not out.exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_connecting_ends_the_sweep_at_once(all_fmus, fmu_cache, tmp_path,
                                                         signum):
    with listener(None) as (address, accepted):
        proc = subprocess.Popen([*FLEXLINK, "sweep", *_POINTS, "--out", str(tmp_path / "s"),
                                 "--scheduler", address, "--connect-timeout", "300"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=_env(fmu_cache))
        try:
            deadline = time.monotonic() + 60
            while not accepted:  # the sweep is connecting
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(0.02)
            proc.send_signal(signum)
            sent = time.perf_counter()
            code = proc.wait(timeout=10)
            seconds = time.perf_counter() - sent
            stderr = proc.stderr.read()
        finally:
            proc.kill()
            proc.communicate()
    assert code == 128 + signum, stderr
    assert seconds < 1.0, seconds
    assert "Traceback" not in stderr


def test_a_scheduler_without_workers_is_said_even_with_json(all_fmus, fmu_cache, tmp_path):
    out = tmp_path / "idle"
    with dask_processes(tmp_path, None, _env(fmu_cache)) as (address, _):
        proc, seconds = _scheduler_sweep(fmu_cache, out, address, "--cluster-timeout", "1",
                                         "--json")
    assert proc.returncode == 1, proc.stderr
    assert f"waiting for workers on {address} (up to 1 s: --cluster-timeout)" in proc.stderr
    record = json.loads(proc.stdout)
    assert record["totals"]["error"] == 2 and record["status"] == "complete"
    assert [r["error"] for r in _rows(out)] == [
        f"no worker on the cluster at {address} for 1 s (--cluster-timeout): its workers "
        "were lost or never came"] * 2


def test_the_new_bounds_options_are_checked_with_the_others(fmu_cache, tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    result = CliRunner().invoke(main, [
        "sweep", "--grid", "plant.payload_mass=1,2", "--connect-timeout", "nan",
        "--cluster-timeout", "0", "--max-points", "-3", "--out", str(tmp_path / "s")])
    assert result.exit_code == 2
    for fragment in ("--max-points -3: must be at least 1",
                     "--connect-timeout bounds reaching --scheduler: it needs --scheduler",
                     "--connect-timeout nan: must be a number of seconds in (0, 86400]",
                     "--cluster-timeout 0.0: must be a number of seconds in (0, 86400]",
                     "4 problems"):
        assert fragment in result.output
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(("args", "fmi", "master"), [
    ((), 2, "jacobi"),  # the file's master stands, the default standard
    (("--fmi", "3", "--master", "gauss-seidel"), 3, "gauss-seidel"),  # the command line wins
])
def test_a_config_sweep_takes_fmi_and_master_from_the_command_line_only_when_given(
        tmp_path, monkeypatch, args, fmi, master):
    import flexlink.orchestrator.sweep as sweep_package

    seen = {}

    def planned(spec, **_kwargs):
        seen["base"] = spec.base
        raise sweep_package.SweepStopped("planned")

    monkeypatch.setattr(sweep_package, "plan_sweep", planned)
    config = tmp_path / "sweep.toml"
    config.write_text('[sweep]\nmaster = "jacobi"\ngrid = { controller = ["csmc", "fsmc"] }\n')
    result = CliRunner().invoke(main, ["sweep", "--config", str(config), "--dry-run", *args])
    assert "allowed are" not in result.output
    assert (seen["base"].fmi, seen["base"].master) == (fmi, master)
