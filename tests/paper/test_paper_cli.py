"""``flexlink paper`` end to end: eight runs, Figs. 2-14, report.md and report.json."""

from __future__ import annotations

import csv
import json
import math
import re
import socket

import numpy as np
import pytest
from click.testing import CliRunner

from flexlink.cli import main

from .conftest import run_folder, summary_of

FIGURES = range(2, 15)
CASES = [f"{c}-{s}-{m}mode" for c in ("csmc", "fsmc") for s in ("true", "observer")
         for m in (1, 2)]
#: The paper's printed numbers (section 5), typed from the paper, not from flexlink.
PAPER = {
    ("csmc-true-1mode", "max_abs_tip_deflection"): 10.8, ("fsmc-true-1mode",
                                                          "max_abs_tip_deflection"): 4.08,
    ("csmc-true-1mode", "max_abs_torque"): 232.0, ("fsmc-true-1mode", "max_abs_torque"): 87.4,
    ("csmc-true-2mode", "max_abs_tip_deflection"): 14.4, ("fsmc-true-2mode",
                                                          "max_abs_tip_deflection"): 3.36,
    ("csmc-true-2mode", "max_abs_torque"): 305.0, ("fsmc-true-2mode", "max_abs_torque"): 71.0,
    ("csmc-true-1mode", "settling_time"): 2.7, ("csmc-observer-1mode", "settling_time"): 2.7,
}


def _row(report, *inputs):
    found = [r for r in report["rows"] if r["inputs"] == [list(i) for i in inputs]]
    assert len(found) == 1, inputs
    return found[0]


def test_every_case_ran_into_its_own_run_folder(paper_out, report):
    out, result = paper_out
    assert sorted(report["cases"]) == sorted(CASES)
    for name in CASES:
        summary = summary_of(out, name)
        assert summary["status"] == "complete" and summary["final_time"] == 5.0
        assert summary["step"] == 0.001 and summary["master"] == "gauss-seidel"
        config = (run_folder(out, name) / "config.toml").read_text()
        controller, states, modes = name.split("-")
        assert f'fmu = "{controller}"' in config and f"n_modes = {modes[0]}" in config
        wiring = "observer.theta_hat" if states == "observer" else "plant.theta"
        assert f'from = "{wiring}"\nto = "controller.theta"' in config
        # the paper's initial estimate (section 5), set explicitly
        for param, value in (("theta_hat_start", 0.1), ("q1_hat_start", 0.004),
                             ("theta_dot_hat_start", 0.2), ("q1_dot_hat_start", 0.5)):
            assert f"{param} = {value!r}" in config
    assert str(out / "report.md") in result.output


def test_every_figure_is_written_and_embedded_in_the_report(paper_out):
    out, _ = paper_out
    text = (out / "report.md").read_text()
    for number in FIGURES:
        png = out / f"fig{number:02d}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"![Fig. {number}](fig{number:02d}.png)" in text
    assert sorted(p.name for p in out.glob("fig*.png")) == [f"fig{n:02d}.png" for n in FIGURES]


def test_the_report_table_holds_the_paper_column_as_printed(report):
    for (case, key), printed in PAPER.items():
        assert _row(report, (case, key))["paper"] == printed


def test_report_numbers_equal_the_runs_summary_values(paper_out, report):
    out, _ = paper_out
    text = (out / "report.md").read_text()
    table = [line for line in text.splitlines() if re.match(r"\| \d+ \|", line)]
    assert len(table) == len(report["rows"]) == 22
    checked = 0
    for number, row in enumerate(report["rows"], 1):
        values = [summary_of(out, case)[key] for case, key in row["inputs"]]
        if len(values) == 1:
            assert row["value"] == row["scale"] * values[0]
        elif len(values) == 2:
            assert row["value"] == values[0] / values[1]
        else:
            continue  # computed from results.csv: see the convergence test
        checked += 1
        # the markdown row shows the same number (4 significant digits) and deviation
        cells = [c.strip() for c in table[number - 1].split(" | ")]
        assert cells[3].split()[0] == f"{row['value']:.4g}"
        assert cells[4] == f"{100 * (row['value'] / row['paper'] - 1):+.1f} %"
    assert checked == 20


def test_one_mode_true_state_rows_agree_with_the_printed_values(report):
    # the bands of tests/test_cli.py (the controller issues)
    settling = _row(report, ("csmc-true-1mode", "settling_time"))["value"]
    assert settling == pytest.approx(2.7, abs=0.1)
    tip = _row(report, ("csmc-true-1mode", "max_abs_tip_deflection"))
    assert tip["value"] == pytest.approx(10.8, rel=0.05) and tip["unit"] == "mm"
    assert _row(report, ("csmc-true-1mode", "max_abs_torque"))["value"] == pytest.approx(
        232.0, rel=0.05)
    assert _row(report, ("fsmc-true-1mode", "max_abs_tip_deflection"))["value"] == \
        pytest.approx(4.08, rel=0.10)
    assert _row(report, ("fsmc-true-1mode", "max_abs_torque"))["value"] == pytest.approx(
        87.4, rel=0.10)
    same = _row(report, ("fsmc-true-1mode", "settling_time"), ("csmc-true-1mode",
                                                                "settling_time"))
    assert abs(same["value"] - 1.0) <= 0.10


def _read(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, i] for i, name in enumerate(rows[0])}


@pytest.mark.parametrize("controller", ["csmc", "fsmc"])
def test_observer_convergence_row_is_the_decay_of_the_errors_in_results_csv(
        paper_out, report, controller):
    out, _ = paper_out
    name = f"{controller}-observer-1mode"
    row = next(r for r in report["rows"] if r["claim"].startswith("observer errors")
               and r["case"].startswith(controller.upper()))
    assert name in row["source"] and row["paper"] == 0.02
    data = _read(run_folder(out, name) / "results.csv")
    latest = 0.0
    for true, est in (("theta", "theta_hat"), ("q1", "q1_hat"), ("theta_dot", "theta_dot_hat"),
                      ("q1_dot", "q1_dot_hat")):
        error = np.abs(data[f"observer.{est}"] - data[f"plant.{true}"])
        above = np.flatnonzero(error > 0.02 * error.max())
        latest = max(latest, data["time"][above[-1] + 1])
    assert row["value"] == latest
    # from the paper's estimate the start-up stage (error poles with real parts of 600 rad/s
    # and faster) brings the error to 2 % by the switch-on, the paper's 0.02 s, and no
    # sooner than its slowest pole's decay to 2 % allows
    assert math.log(1 / 0.02) / 600.0 < row["value"] <= 0.02


def test_observer_rows_compare_peaks_with_and_without_the_observer(paper_out, report):
    out, _ = paper_out
    row = _row(report, ("fsmc-observer-1mode", "max_abs_torque"),
               ("fsmc-true-1mode", "max_abs_torque"))
    data = _read(run_folder(out, "fsmc-observer-1mode") / "results.csv")
    peak_at = data["time"][np.argmax(np.abs(data["controller.tau"]))]
    assert f"t = {peak_at:.3f} s" in row["known"]
    assert row["value"] > 1.0  # the kick at the switch-on: a deterioration the paper denies


def test_every_deviation_has_a_sentence(report):
    for row in report["rows"]:
        assert row["known"].endswith(".") and len(row["known"]) > 40, row["claim"]
        assert row["deviation"] is not None and math.isfinite(row["deviation"])


def test_the_cases_ran_as_one_sweep(paper_out, report):
    out, _ = paper_out
    sweep = json.loads((out / "sweep" / "sweep.json").read_text())
    assert sweep["status"] == "complete" and sweep["totals"]["complete"] == 8
    assert [a["name"] for a in sweep["spec"]["axes"]] == ["plant_modes", "controller", "states"]
    with open(out / "sweep" / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        name = f"{row['controller']}-{row['states']}-{row['plant_modes']}mode"
        folder = report["cases"][name]["folder"]
        assert folder == f"sweep/runs/{name}"
        assert float(row["max_abs_torque"]) == summary_of(out, name)["max_abs_torque"]


def test_unreachable_scheduler_exits_2_before_anything_runs(fmu_cache, tmp_path):
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    result = CliRunner().invoke(main, ["paper", "--out", str(tmp_path / "p"), "--scheduler",
                                       address])
    assert result.exit_code == 2, result.output
    assert f"--scheduler {address}: nothing listens there (connection refused)" in result.output
    assert not (tmp_path / "p" / "sweep").exists() and not (tmp_path / "p" / "report.md").exists()


def test_a_case_that_did_not_complete_leaves_its_rows_without_a_value(paper_out, tmp_path):
    import dataclasses

    from flexlink.paper.cases import PAPER_CASES, Case, CaseRun
    from flexlink.paper.claims import compare
    from flexlink.paper.report import write_report
    from flexlink.paper.run_data import load_run

    out, _ = paper_out
    runs = {case: load_run(run_folder(out, case.name)) for case in PAPER_CASES}
    broken = Case("fsmc", "true", 1)
    runs[broken] = dataclasses.replace(runs[broken], summary={**runs[broken].summary,
                                                               "status": "failed"})
    rows = compare(runs)
    touched = [r for r in rows if any(name == broken.name for name, _ in r.inputs)]
    assert len(touched) == 5  # tip, torque, FSMC / CSMC settling, observer / true x 2
    for row in touched:
        assert row.value is None and row.deviation is None and "did not complete" in row.known
    untouched = [r for r in rows if r not in touched and r.inputs]
    assert all(r.value is not None for r in untouched)
    ran = [CaseRun(c, run_folder(out, c.name), "failed" if c == broken else "complete")
           for c in PAPER_CASES]
    md, _ = write_report(tmp_path, rows, runs, ran, {})
    text = md.read_text()
    # (the runs are outside this report's folder: named by their full path)
    assert f"| FSMC, true states, 1 mode | `{run_folder(out, broken.name)}` | failed |" in text
    assert text.count("| n/a | n/a |") == 5
    assert text.count("Not drawn: a run it needs is missing.") == 13


def test_busy_or_unwritable_out_exits_2_before_running(paper_out, tmp_path):
    import fcntl
    import os

    out = tmp_path / "held"
    out.mkdir()
    fd = os.open(out / ".paper.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.pwrite(fd, b"12345\n", 0)
        result = CliRunner().invoke(main, ["paper", "--out", str(out)])
    finally:
        os.close(fd)
    assert result.exit_code == 2
    assert f"--out {str(out)!r}: another flexlink paper (process 12345)" in result.output
    assert not (out / "sweep").exists()
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = CliRunner().invoke(main, ["paper", "--out", str(blocker / "sub")])
    assert result.exit_code == 2 and "cannot be written" in result.output


def test_ctrl_c_keeps_the_finished_runs_and_exits_130(fmu_cache, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "paper"
    env = {**os.environ, "FLEXLINK_CACHE": str(fmu_cache)}
    proc = subprocess.Popen([sys.executable, "-m", "flexlink", "paper", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 180

    def rows_so_far() -> int:  # the sweep's staging sweep.csv, appended as points finish
        return max((len(p.read_text().splitlines()) - 1
                    for p in out.glob(".sweep.partial-*/sweep.csv")), default=0)

    while rows_so_far() < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 130, stderr
    assert "no report written" in stderr
    assert not (out / "report.md").exists()
    sweep = json.loads((out / "sweep" / "sweep.json").read_text())
    assert sweep["status"] == "interrupted"
    with open(out / "sweep" / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert 1 <= len(rows) < 8 and {r["status"] for r in rows} == {"complete"}
    for row in rows:  # every finished case kept its run folder
        folder = out / "sweep" / "runs" / f"{row['controller']}-{row['states']}-" \
            f"{row['plant_modes']}mode"
        assert json.loads((folder / "summary.json").read_text())["status"] == "complete"
