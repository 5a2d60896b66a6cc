"""``flexlink robustness``: the verdict of a point, the map's table and heat maps, and the
command end to end on a small grid whose verdicts are known from the full map (the
paper's design fails at E 0.8x and vibrates at 1.2x for the CSMC on true states; the
robust design holds at all four corners)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexlink.cli import main
from flexlink.robustness import (
    METRICS,
    RobustnessMap,
    envelope_grid,
    heat_map,
    map_files,
    verdict,
    write_map,
)

E0, P0 = 71.70e9, 3.405
FLEXLINK = [sys.executable, "-m", "flexlink"]
STUDIES = Path(__file__).resolve().parents[1] / "studies"

#: A row of ``sweep.csv`` (text cells) that holds: just inside both limits.
HOLDS = {"status": "complete", "settling_time": "2.79", "rms_tip_deflection_at_rest": "9.9e-5",
         "rms_torque_at_rest": "4.99", "max_abs_torque": "23.2", "error": ""}


@pytest.mark.parametrize("changes, expected", [
    ({}, "hold"),
    ({"rms_tip_deflection_at_rest": "1e-4", "rms_torque_at_rest": "5.0"}, "hold"),  # limits
    ({"rms_tip_deflection_at_rest": "1.01e-4"}, "vibrates"),
    ({"rms_torque_at_rest": "5.01"}, "vibrates"),
    ({"rms_torque_at_rest": ""}, "vibrates"),  # ended before the rest window
    ({"settling_time": ""}, "unsettled"),
    ({"settling_time": "", "rms_torque_at_rest": "40"}, "unsettled"),
    ({"status": "failed", "error": "plant failed at t = 0.085 s: ..."}, "failed"),
    ({"status": "error", "error": "the cluster could not run it"}, "failed"),
])
def test_the_verdict_of_a_row(changes, expected):
    assert verdict({**HOLDS, **changes}) == expected


def test_the_verdict_reads_python_values_as_sweep_rows_hold_them():
    """``PointRow.as_dict()`` holds numbers and None where sweep.csv has text."""
    row = {"status": "complete", "settling_time": 2.79, "rms_tip_deflection_at_rest": 2e-4,
           "rms_torque_at_rest": 0.2}
    assert verdict(row) == "vibrates"
    assert verdict({**row, "rms_tip_deflection_at_rest": 1e-5}) == "hold"
    assert verdict({**row, "settling_time": None}) == "unsettled"


def test_the_default_grid_spans_the_envelope_with_the_nominal_point():
    """E 0.8, 0.9, 1, 1.1, 1.2 x 71.70 GPa and payload 0.25, 0.5, 1, 2 x 3.405 kg."""
    grid = envelope_grid()
    assert grid["youngs_modulus"] == [57.36e9, 64.53e9, 71.70e9, 78.87e9, 86.04e9]
    assert grid["payload_mass"] == [0.85125, 1.7025, 3.405, 6.81]
    assert envelope_grid(points={"youngs_modulus": 2, "payload_mass": 1}) == {
        "youngs_modulus": [57.36e9, 86.04e9], "payload_mass": [3.405]}


def test_the_study_sweeps_the_maps_grid():
    """studies/robustness.toml (for ``flexlink sweep``) is the command's default grid."""
    import tomllib

    grid = tomllib.loads((STUDIES / "robustness.toml").read_text())["sweep"]["grid"]
    default = envelope_grid()
    assert grid["plant.youngs_modulus"] == default["youngs_modulus"]
    assert grid["plant.payload_mass"] == default["payload_mass"]


def _row(design, e, p, **metrics):
    return {"design": design, "controller": "csmc", "states": "true",
            "plant.youngs_modulus": repr(e * E0), "plant.payload_mass": repr(p * P0),
            **HOLDS, **metrics}


#: Six points of one loop and design (E 0.8, 1, 1.2 x; payload 0.5, 2 x), one missing.
ROWS = [
    _row("paper", 0.8, 0.5, status="failed", error="observer failed at t = 0.2 s: diverged",
         settling_time="", rms_torque_at_rest="", rms_tip_deflection_at_rest=""),
    _row("paper", 1.0, 0.5),
    _row("paper", 1.2, 0.5, rms_tip_deflection_at_rest="3e-4", max_abs_torque="133"),
    _row("paper", 0.8, 2.0, settling_time="", max_abs_torque="3.7e4"),
    _row("paper", 1.0, 2.0, rms_torque_at_rest="26.0", max_abs_torque="420"),
]
#: What each cell shows in the settling-time map: (payload index, E index) -> text.
SETTLING_TEXTS = {(0, 0): "F observer", (0, 1): "2.79", (0, 2): "2.79\nV",
                  (1, 0): "-", (1, 1): "2.79\nV", (1, 2): "n/r"}


def test_the_table_and_the_heat_maps_mark_each_cell_as_its_row(tmp_path):
    grid = {"youngs_modulus": [0.8 * E0, E0, 1.2 * E0], "payload_mass": [0.5 * P0, 2 * P0]}
    robustness = RobustnessMap.from_rows(ROWS, grid=grid)
    written = write_map(tmp_path, robustness, {"master": "gauss-seidel", "stop": 5.0})
    assert sorted(p.name for p in written) == sorted(
        ["map.md", "map.json", *(map_files(m) for m in METRICS)])
    for metric in METRICS:
        assert (tmp_path / map_files(metric)).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (tmp_path / "map.md").read_text()
    assert "| 0.5x | F observer | 2.79 s / 23.2 / 4.99 | V 2.79 s / 133 / 4.99 (0.3 mm) |" \
        in table
    assert "| 2x | - / 3.7e+04 / 4.99 | V 2.79 s / 420 / 26 (0.099 mm) | n/r |" in table
    counts = json.loads((tmp_path / "map.json").read_text())["designs"]["paper"]
    assert counts == {"points": 6, "hold": 1, "vibrates": 2, "unsettled": 1, "failed": 1,
                      "not run": 1, "per_loop_hold": {"csmc/true": 1}}
    fig = heat_map(robustness, "settling_time")
    texts = {tuple(map(int, t.get_gid().split(":")[1:])): t.get_text()
             for t in fig.axes[0].texts if (t.get_gid() or "").startswith("cell:")}
    assert texts == SETTLING_TEXTS
    # the peak-torque map shows no value for the failed point (a run cut short)
    fig = heat_map(robustness, "max_abs_torque")
    texts = {tuple(map(int, t.get_gid().split(":")[1:])): t.get_text()
             for t in fig.axes[0].texts if (t.get_gid() or "").startswith("cell:")}
    assert texts[0, 0] == "F observer" and texts[1, 0] == "3.7e+04\n-"
    assert texts[1, 1] == "420\nV"


def _env(fmu_cache):
    return {**os.environ, "FLEXLINK_CACHE": str(fmu_cache)}


#: The command's small map: the CSMC on true states at the envelope's four corners, both
#: designs (8 points, 5 s each).
CORNERS = ["robustness", "--controller", "csmc", "--states", "true", "--points",
           "youngs_modulus=2", "--points", "payload_mass=2", "--workers", "2"]


def _rows(out: Path) -> list[dict]:
    with open(out / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_command_maps_both_designs_at_the_corners(fmu_cache, tmp_path):
    out = tmp_path / "map"
    proc = subprocess.run([*FLEXLINK, *CORNERS, "--out", str(out)], capture_output=True,
                          text=True, env=_env(fmu_cache), timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split() == ["points", "that", "hold", "paper", "robust"]
    assert lines[1].split() == ["CSMC", "on", "true", "states", "0", "of", "4", "4", "of", "4"]
    rows = _rows(out)
    assert len(rows) == 8 and {r["status"] for r in rows} <= {"complete", "failed"}
    by_point = {(r["design"], float(r["plant.youngs_modulus"]) / E0,
                 float(r["plant.payload_mass"]) / P0): r for r in rows}
    expected = {("paper", 0.8): "failed", ("paper", 1.2): "vibrates",
                ("robust", 0.8): "hold", ("robust", 1.2): "hold"}
    for (design, e, _), row in by_point.items():
        assert verdict(row) == expected[design, round(e, 3)], row
    for p in (0.25, 2.0):
        assert by_point["paper", 0.8, p]["error"].startswith("plant failed at")
    table = (out / "map.md").read_text()
    assert "| 0.25x | F plant | V " in table and "| 2x | F plant | V " in table
    robust_rows = [line for line in table.split("## robust")[1].splitlines()
                   if line.startswith("| 0.25x") or line.startswith("| 2x")]
    assert len(robust_rows) == 2 and all(line.count(" s / ") == 2 for line in robust_rows)
    # the heat maps drawn again from sweep.csv show the marks of its rows
    robustness = RobustnessMap.from_rows(rows)
    fig = heat_map(robustness, "rms_torque_at_rest")
    paper, robust = ([t.get_text() for t in ax.texts if (t.get_gid() or "").startswith("cell:")]
                     for ax in fig.axes[:2])
    assert sorted(text.split("\n")[-1] for text in paper) == ["F plant", "F plant", "V", "V"]
    assert len(robust) == 4 and all(float(text) < 5 for text in robust)  # a value, no mark
    record = json.loads((out / "map.json").read_text())
    assert record["designs"]["paper"]["failed"] == 2
    assert record["designs"]["robust"]["hold"] == 4
    manifest = json.loads((out / ".flexlink-manifest.json").read_text())["entries"]
    assert {"map.md", "map.json", "sweep.csv", *(map_files(m) for m in METRICS)} <= \
        set(manifest)
    # its own folder is taken again; --resume runs none of the points again
    again = subprocess.run([*FLEXLINK, *CORNERS, "--out", str(out), "--resume"],
                           capture_output=True, text=True, env=_env(fmu_cache), timeout=600)
    assert again.returncode == 0, again.stderr
    totals = json.loads((out / "sweep.json").read_text())["totals"]
    assert totals["resumed"] == 8 and totals["run"] == 0
    assert (out / "map.md").read_text() == table


def test_a_signal_leaves_the_map_of_the_rows_so_far(fmu_cache, monkeypatch, tmp_path):
    """A stop noted before any point ran: the folder holds the map, every cell n/r."""
    from flexlink.orchestrator.stopping import StopRequest
    from flexlink.orchestrator.sweep import plan_sweep

    from flexlink.robustness import map_spec, run_map

    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    points = {"youngs_modulus": 1, "payload_mass": 2}
    loops = [("csmc", "true")]
    spec, _ = map_spec(("robust",), loops, points, stop=0.2)
    plan = plan_sweep(spec)
    request = StopRequest()
    request.signum = signal.SIGTERM
    made = run_map(tmp_path / "map", designs=("robust",), loops=loops, points=points,
                   stop=0.2, plan=plan, stop_request=request)
    assert made.sweep.status == "terminated"
    record = json.loads((tmp_path / "map" / "map.json").read_text())
    assert record["settings"]["status"] == "terminated"
    assert record["designs"]["robust"]["not run"] == 2
    table = (tmp_path / "map" / "map.md").read_text()
    assert "| 0.25x | n/r |" in table and "| 2x | n/r |" in table


@pytest.mark.parametrize("args, message", [
    (["--points", "youngs_modulus=0"], "--points 'youngs_modulus=0': N must be a whole "
                                       "number from 1 to 50"),
    (["--points", "damping=3"], "--points 'damping=3': expected NAME=N with NAME one of "
                                "youngs_modulus, payload_mass"),
    (["--workers", "0"], "--workers 0: must be at least 1"),
    (["--stop", "-1"], "--stop -1.0: must be a finite number > 0 [s]"),
])
def test_a_bad_option_exits_2_naming_it(args, message, tmp_path):
    result = CliRunner().invoke(main, ["robustness", *args, "--out", str(tmp_path / "m")])
    assert result.exit_code == 2
    assert message in result.output
    assert not (tmp_path / "m").exists()


def test_a_folder_of_other_files_is_refused_untouched(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    result = CliRunner().invoke(main, ["robustness", "--out", str(out)])
    assert result.exit_code == 2
    assert "the folder holds files flexlink did not write (notes.txt)" in result.output
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_the_paper_report_quotes_a_map_in_its_folder(tmp_path):
    """``flexlink paper``'s report names the command; with a map in OUT/robustness it
    quotes that map's counts and embeds its heat maps."""
    from flexlink.paper.report import robustness_section

    lines, counts = robustness_section(tmp_path)
    assert counts is None
    assert "`flexlink robustness --out OUT/robustness` (OUT: this report's folder)" in \
        "\n".join(lines)
    assert "Young's modulus 0.8-1.2x and payload 0.25-2x" in "\n".join(lines)
    (tmp_path / "robustness").mkdir()
    write_map(tmp_path / "robustness", RobustnessMap.from_rows(ROWS), {"stop": 5.0})
    lines, counts = robustness_section(tmp_path)
    text = "\n".join(lines)
    assert counts["paper"]["hold"] == 1 and counts["paper"]["points"] == 6
    assert "(stop 5.0): paper: 1 of 6 points hold." in text
    for metric in METRICS:
        assert f"(robustness/{map_files(metric)})" in text
