"""``results.csv``: the writer process gives numpy's bytes, keeps every row it was
handed when the run dies, and reports a failed write as the ``OSError`` it was."""

from __future__ import annotations

import errno
import io
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from flexlink.orchestrator import results_process
from flexlink.orchestrator.results import ResultsWriter, csv_header

AWKWARD = [0.0, -0.0, 1.0, -1.5, 0.1, 1 / 3, 1e-5, 1e-4, 123456789012345678.0, 1e16,
           1e17, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -2.5e-12,
           np.pi * 1e8]


def _numpy_csv(times, values) -> str:
    out = io.StringIO()
    np.savetxt(out, np.column_stack((times, values)), delimiter=",", fmt="%.17g")
    return out.getvalue()


def _blocks(rng, n_blocks=4, rows=37, width=5):
    blocks = []
    for b in range(n_blocks):
        values = rng.normal(scale=10.0 ** rng.integers(-8, 8, size=width), size=(rows, width))
        times = np.arange(b * rows, (b + 1) * rows) * 1e-3
        blocks.append((times, values))
    return blocks


def test_rows_are_the_bytes_numpy_savetxt_writes():
    values = np.array(AWKWARD + [-v for v in AWKWARD]).reshape(-1, 4)
    times = np.arange(len(values)) * 1e-3
    expected = _numpy_csv(times, values)
    flat = np.column_stack((times, values)).ravel().tolist()
    assert results_process.format_rows(flat, 5) == expected


def test_a_partial_row_is_refused():
    with pytest.raises(ValueError, match="7 numbers do not make rows of 3"):
        results_process.format_rows([0.0] * 7, 3)


@pytest.mark.parametrize("in_process", [False, True])
def test_the_streamed_file_is_the_header_and_numpys_rows(tmp_path, in_process):
    columns = [f"p.y{i}" for i in range(5)]
    blocks = _blocks(np.random.default_rng(7))
    writer = ResultsWriter(tmp_path / "results.csv", in_process=in_process)
    writer.start(columns)
    for times, values in blocks:
        writer.block(times, values)
    writer.close()
    expected = csv_header(columns) + "\n" + "".join(_numpy_csv(*b) for b in blocks)
    assert (tmp_path / "results.csv").read_text() == expected


def test_the_writer_runs_in_its_own_session_so_ctrl_c_never_reaches_it(tmp_path):
    writer = ResultsWriter(tmp_path / "results.csv")
    writer.start(["a"])
    try:
        assert os.getsid(writer._process.pid) != os.getsid(0)
    finally:
        writer.close()


_SCRIPT = """
import os, resource, signal, sys
import numpy as np
from pathlib import Path
from flexlink.orchestrator.results import ResultsWriter
out, action = Path(sys.argv[1]), sys.argv[2]
if action == "limit":  # the writer process inherits it
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, resource.RLIM_INFINITY))
writer = ResultsWriter(out)
writer.start([f"p.y{i}" for i in range(5)])
rows = np.arange(500 * 5, dtype=float).reshape(500, 5) * 0.1
try:
    for b in range(20):
        writer.block(np.arange(500) + 500.0 * b, rows)
        if action == "kill" and b == 2:
            os.kill(os.getpid(), signal.SIGKILL)
    writer.close()
except OSError as exc:
    print(exc.errno, exc.filename, exc.strerror)
    sys.exit(3)
"""


def _run(tmp_path, action):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(_SCRIPT),
                           str(tmp_path / "results.csv"), action],
                          capture_output=True, text=True, timeout=120)


def test_a_file_size_limit_is_the_oserror_of_the_write(tmp_path):
    proc = _run(tmp_path, "limit")
    assert proc.returncode == 3, proc.stderr
    number, filename, _ = proc.stdout.split(" ", 2)
    assert int(number) == errno.EFBIG
    assert filename == str(tmp_path / "results.csv")
    assert 0 < (tmp_path / "results.csv").stat().st_size <= 20_000


def test_a_killed_run_keeps_every_row_it_handed_over(tmp_path):
    proc = _run(tmp_path, "kill")
    assert proc.returncode == -9, proc.stderr
    lines = (tmp_path / "results.csv").read_text().splitlines()
    for _ in range(100):  # the writer finishes on its own after the run died
        if len(lines) == 1 + 3 * 500:
            break
        subprocess.run(["sleep", "0.05"], check=True)
        lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(lines) == 1 + 3 * 500
    assert lines[-1].split(",")[0] == "1499"


def test_the_writer_process_reports_a_failed_write(tmp_path):
    fd = os.open("/dev/full", os.O_WRONLY)
    proc = subprocess.run([sys.executable, "-I", results_process.__file__, str(fd), "2"],
                          input=np.arange(4.0).tobytes(), capture_output=True,
                          pass_fds=(fd,), timeout=60)
    os.close(fd)
    assert proc.returncode == results_process.WRITE_FAILED
    number, message = proc.stderr.decode().strip().split("\t")
    assert int(number) == errno.ENOSPC and "space" in message


def test_the_environment_can_keep_the_rows_in_the_run_process(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXLINK_RESULTS_PROCESS", "0")
    writer = ResultsWriter(tmp_path / "results.csv")
    writer.start(["a"])
    writer.block(np.array([0.0, 0.5]), np.array([[1.0], [-0.25]]))
    assert writer._process is None
    writer.close()
    assert (tmp_path / "results.csv").read_text() == '"time","a"\n0,1\n0.5,-0.25\n'


def test_a_writer_process_that_cannot_start_leaves_the_rows_in_the_run(tmp_path, monkeypatch):
    def refused(*args, **kwargs):
        raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")

    monkeypatch.setattr(subprocess, "Popen", refused)
    writer = ResultsWriter(tmp_path / "results.csv")
    writer.start(["a"])
    writer.block(np.array([0.0, 1e-3]), np.array([[2.0], [3.0]]))
    writer.close()
    assert writer.in_process
    assert (tmp_path / "results.csv").read_text() == '"time","a"\n0,2\n0.001,3\n'
