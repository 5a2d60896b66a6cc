"""The sweep's pieces without a cluster: axes, grid and samples, the plan's checks, a point
run in-process with reused FMU instances, the folder's rows and resume."""

from __future__ import annotations

import csv
import json
import math
import signal

import numpy as np
import pytest
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.job import summarise_job
from flexlink.orchestrator.pool import thread_pool
from flexlink.orchestrator.scenario import (
    ScenarioOptions,
    build_system,
    prepare_simulation,
)
from flexlink.orchestrator.stopping import StopRequest
from flexlink.orchestrator.sweep import (
    METRIC_COLUMNS,
    PointRow,
    SweepSpec,
    parse_axis,
    plan_sweep,
    run_point,
    sweep_from_table,
)
from flexlink.orchestrator.sweep.output import SweepFolder, read_rows, sweep_columns
from flexlink.orchestrator.sweep.progress import SweepProgress


@pytest.fixture(autouse=True)
def _cache(fmu_cache, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))


# ------------------------------------------------------------------ axes
def test_a_range_gives_evenly_spaced_values_as_typed():
    axis = parse_axis("step=0.001:0.005:5")
    assert axis.values == (0.001, 0.002, 0.003, 0.004, 0.005)  # not 0.0030000000000000005
    assert axis.span == (0.001, 0.005)
    assert parse_axis("plant.n_modes=1:2:2").values == (1, 2)  # integers stay integers
    assert parse_axis("plant.payload_mass=1:2:3").values == (1.0, 1.5, 2.0)
    assert all(isinstance(v, float) for v in parse_axis("plant.payload_mass=1:2:3").values)


def test_a_list_reads_each_value_as_toml():
    assert parse_axis("controller=csmc,fsmc").values == ("csmc", "fsmc")
    assert parse_axis("master=gauss-seidel,jacobi").values == ("gauss-seidel", "jacobi")
    axis = parse_axis("plant.payload_mass=2, 3.405 ,1e1")
    assert axis.values == (2, 3.405, 10.0) and isinstance(axis.values[0], int)
    assert parse_axis("plant.centrifugal_stiffening=true,false").values == (True, False)


@pytest.mark.parametrize("text, fragment", [
    ("foo=1,2", "unknown name 'foo'; allowed: INSTANCE.PARAMETER, step, stop, master"),
    ("plant.payload_mass", "expected NAME=V1,V2,... or NAME=START:STOP:COUNT"),
    ("plant.payload_mass=", "no values (an empty axis runs nothing)"),
    ("plant.payload_mass=1:2:0", "the range's count 0 must be a whole number >= 1"),
    ("plant.payload_mass=1:2:x", "the range's count 'x' must be a whole number >= 1"),
    ("plant.payload_mass=1:nan:3", "the range's stop nan must be a finite number"),
    ("plant.payload_mass=1:2:1", "a range of count 1 holds one value"),
    ("plant.payload_mass=1,,2", "an empty value between commas"),
    ("controller=csmc,pid", "'pid' not allowed; allowed: csmc, fsmc"),
    ("plant_modes=1,3", "3 not allowed; allowed: 1, 2"),
    ("step=fast", "'fast': must be numbers [s]"),
    ("plant.payload_mass=1,1", "a value is given twice"),
])
def test_a_bad_axis_names_the_problem(text, fragment):
    with pytest.raises(ConfigError) as caught:
        parse_axis(text)
    assert fragment in str(caught.value)


def test_the_grid_is_the_product_last_axis_fastest():
    spec = SweepSpec.from_text(["plant_modes=1,2", "plant.payload_mass=3,4,5"])
    points = spec.points()
    assert len(points) == 6
    assert points[:3] == [{"plant_modes": 1, "plant.payload_mass": m} for m in (3, 4, 5)]
    assert points[3] == {"plant_modes": 2, "plant.payload_mass": 3}


def test_samples_are_reproducible_and_inside_the_ranges():
    grid = ["plant.payload_mass=1.7:6.8:2", "plant.n_modes=1:2:2", "controller=csmc,fsmc"]
    first = SweepSpec.from_text(grid, samples=200, seed=7).points()
    again = SweepSpec.from_text(grid, samples=200, seed=7).points()
    other = SweepSpec.from_text(grid, samples=200, seed=8).points()
    assert first == again and first != other and len(first) == 200
    masses = np.array([p["plant.payload_mass"] for p in first])
    assert masses.min() >= 1.7 and masses.max() <= 6.8
    assert len(set(masses)) == 200  # drawn, not the range's two ends
    assert {p["plant.n_modes"] for p in first} == {1, 2}
    assert all(isinstance(p["plant.n_modes"], int) for p in first)
    assert {p["controller"] for p in first} == {"csmc", "fsmc"}
    # Uniform draws: the mean of 200 draws on [1.7, 6.8] is within 4 standard errors.
    assert abs(masses.mean() - 4.25) < 4 * (5.1 / math.sqrt(12)) / math.sqrt(200)


def test_the_spec_hash_changes_with_what_runs_only():
    base = SweepSpec.from_text(["plant.payload_mass=3,4"], base=ScenarioOptions(stop=1.0))
    same = SweepSpec.from_text(["plant.payload_mass=3,4"], base=ScenarioOptions(stop=1.0))
    assert base.spec_hash == same.spec_hash
    for changed in (SweepSpec.from_text(["plant.payload_mass=3,5"], base=ScenarioOptions(stop=1.0)),
                    SweepSpec.from_text(["plant.payload_mass=3,4"], base=ScenarioOptions(stop=2.0)),
                    SweepSpec.from_text(["plant.payload_mass=3,4"], samples=2, seed=1,
                                        base=ScenarioOptions(stop=1.0))):
        assert changed.spec_hash != base.spec_hash


def test_a_sweep_table_reads_like_the_command_line():
    table = {"controller": "csmc", "stop": 1, "params": {"controller.F3": 10.0},
             "samples": 3, "seed": 2,
             "grid": {"plant.payload_mass": "1:2:3", "step": [0.001, 0.002],
                      "controller.lambda": {"start": 30, "stop": 50, "count": 3}}}
    base, axes, samples, seed, problems = sweep_from_table(table)
    assert problems == []
    assert (base.controller, base.stop, base.params) == ("csmc", 1.0, ("controller.F3=10.0",))
    assert [a.name for a in axes] == ["plant.payload_mass", "step", "controller.lambda"]
    assert axes[0].values == parse_axis("plant.payload_mass=1:2:3").values
    assert axes[2].values == (30, 40, 50) and (samples, seed) == (3, 2)
    *_, problems = sweep_from_table({"grid": {"plant.payload_mass": "heavy"}, "color": 1,
                                     "plant_modes": 3})
    assert "sweep: unknown key 'color'" in problems[0]
    assert any("sweep.plant_modes = 3: allowed: 1, 2" in p for p in problems)
    assert any("a string is a range" in p for p in problems)


# ------------------------------------------------------------------ plan
def test_a_point_is_the_system_cosim_run_makes_from_the_same_options():
    spec = SweepSpec.from_text(["controller=csmc", "plant_modes=1", "controller.F3=10",
                                "step=0.0005"], base=ScenarioOptions(stop=0.2, theta_d=1.0))
    plan = plan_sweep(spec)
    [task] = plan.tasks
    alone, found = build_system(ScenarioOptions(controller="csmc", plant_modes=1, step=0.0005,
                                                stop=0.2, theta_d=1.0,
                                                params=("controller.F3=10",)))
    assert found == [] and task.spec == alone
    assert task.spec.instances["observer"].parameters["communication_step"] == 0.0005
    assert task.points == 401 and task.master == "gauss-seidel"


def test_every_problem_of_every_point_is_reported_once_with_its_points():
    spec = SweepSpec.from_text(["plant.n_modes=1,2.5", "plant.nope=1", "stop=0.5,0.0001",
                                "ctrl.F3=1"], base=ScenarioOptions(step=0.001))
    with pytest.raises(ConfigError) as caught:
        plan_sweep(spec)
    problems = caught.value.problems
    # The points whose experiment is bad cannot be made; every other check runs on the rest.
    assert problems[0].startswith("--grid ctrl.F3: unknown instance 'ctrl'; known: "
                                  "controller, observer, plant (2 points: #0 plant.n_modes=1, "
                                  "plant.nope=1, stop=0.5, ctrl.F3=1; #2 plant.n_modes=2.5")
    assert problems[1].startswith("plant.nope: not a parameter of plant; parameters: ")
    assert problems[2].startswith("--step 0.001: must not exceed --stop 0.0001 (2 points: #1")
    assert problems[3] == ("plant.n_modes = 2.5: plant declares it Integer, got float (point: "
                           "#2 plant.n_modes=2.5, plant.nope=1, stop=0.5, ctrl.F3=1)")
    assert len(problems) == 4
    every = SweepSpec.from_text(["plant.payload_mass=1,2,3", "plant.nope=1"])
    with pytest.raises(ConfigError) as caught:
        plan_sweep(every)
    assert caught.value.problems[0].endswith("(every point)")


def test_axes_that_clash_with_the_options_are_refused():
    spec = SweepSpec.from_text(["plant.payload_mass=3,4", "step=0.001"],
                               base=ScenarioOptions(step=0.002,
                                                    params=("plant.payload_mass=5",)))
    problems = spec.problems()
    assert any("--grid plant.payload_mass and --param plant.payload_mass=5" in p
               for p in problems)
    assert any("--grid step and --step" in p for p in problems)
    on_file = SweepSpec(ScenarioOptions(system={"instances": {}}),
                        (parse_axis("controller=csmc"),))
    assert any("only for a preset" in p for p in on_file.problems())


# -------------------------------------------------------------- a point
def test_a_point_with_reused_instances_equals_a_fresh_run(all_fmus):
    spec = SweepSpec.from_text(["plant.payload_mass=3.405,5.0"],
                               base=ScenarioOptions(stop=0.4))
    plan = plan_sweep(spec)
    pool = thread_pool()
    pool.close()
    outcomes = [run_point(task) for task in (*plan.tasks, plan.tasks[0])]
    assert [o.status for o in outcomes] == ["complete"] * 3
    assert [(o.instantiated, o.reused) for o in outcomes] == [(3, 0), (0, 3), (0, 3)]
    system, _ = build_system(spec.options_for(spec.points()[0]))
    fresh = summarise_job(prepare_simulation(system, "gauss-seidel")).summary
    for key in ("settling_time", "overshoot", "max_abs_tip_deflection", "max_abs_torque",
                "max_abs_estimation_error", "final_time"):
        assert outcomes[2].summary[key] == fresh[key], key  # bit for bit, after a reset
    assert outcomes[1].summary["max_abs_tip_deflection"] != fresh["max_abs_tip_deflection"]
    pool.close()


def test_a_failing_point_is_its_status_and_frees_its_instances(all_fmus):
    # (the paper design: the robust one keeps even F3 = 1e4 in its boundary layer)
    plan = plan_sweep(SweepSpec.from_text(["controller.F3=1e4,7.5"],
                                          base=ScenarioOptions(stop=0.1, design="paper")))
    pool = thread_pool()
    pool.close()
    failed, after = (run_point(task) for task in plan.tasks)
    assert failed.status == "failed" and "diverged" in failed.error
    assert failed.summary["final_time"] < 0.1 and failed.summary["status"] == "failed"
    assert after.status == "complete" and after.instantiated == 3  # nothing kept from it
    pool.close()


def test_a_kept_point_returns_its_run_folder(all_fmus):
    [task] = plan_sweep(SweepSpec.from_text(["plant.payload_mass=4"],
                                            base=ScenarioOptions(stop=0.05))).tasks
    outcome = run_point(task, keep_run=True, reuse=False)
    assert set(outcome.files) == {"config.toml", "results.csv", "summary.json"}
    assert json.loads(outcome.files["summary.json"]) == outcome.summary
    rows = outcome.files["results.csv"].decode().splitlines()
    assert rows[0].startswith('"time",') and len(rows) == 52
    assert "payload_mass = 4" in outcome.files["config.toml"].decode()


# --------------------------------------------------------------- folder
def _row(index, status="complete", **metrics):
    row = PointRow.from_summary(index, {"plant.payload_mass": 3.0 + index},
                                {"settling_time": 2.7, "max_abs_estimation_error":
                                 {"theta": 1e-5, "q1": None}, "master": "jacobi",
                                 **metrics}, status, None, 0.5, "host:1")
    return row


def test_rows_round_trip_through_sweep_csv(tmp_path):
    folder = SweepFolder(tmp_path / "s", ["plant.payload_mass"], "h1")
    folder.open()
    folder.add(_row(1, max_abs_torque=0.1 + 0.2))
    folder.add(_row(0, status="failed", error=None))
    folder.commit({"status": "complete"})
    folder.release()
    with open(tmp_path / "s" / "sweep.csv", newline="") as fh:
        lines = list(csv.reader(fh))
    assert lines[0] == sweep_columns(["plant.payload_mass"])
    assert [line[0] for line in lines[1:]] == ["0", "1"]  # point order at the end
    rows = read_rows(tmp_path / "s" / "sweep.csv", ["plant.payload_mass"])
    assert rows[1].metrics["max_abs_torque"] == 0.1 + 0.2  # repr round-trips every double
    assert rows[1].metrics["max_abs_estimation_error.theta"] == 1e-5
    assert rows[1].metrics["max_abs_estimation_error.q1"] is None
    assert rows[0].status == "failed" and rows[1].values == {"plant.payload_mass": 4.0}
    assert set(rows[1].metrics) == set(METRIC_COLUMNS)
    assert json.loads((tmp_path / "s" / "sweep.json").read_text())["spec_hash"] == "h1"


def test_resume_carries_finished_rows_and_refuses_another_sweep(tmp_path):
    out = tmp_path / "s"
    folder = SweepFolder(out, ["plant.payload_mass"], "h1")
    folder.open()
    (folder.staging / "runs" / "point-0000").mkdir()
    (folder.staging / "runs" / "point-0000" / "results.csv").write_text("kept")
    folder.add(_row(0))
    folder.add(_row(1, status="error"))
    folder.commit({"status": "interrupted"})
    folder.release()
    again = SweepFolder(out, ["plant.payload_mass"], "h1")
    carried = again.open(resume=True)
    assert list(carried) == [0]  # the point that could not run runs again
    again.commit({"status": "complete"})
    again.release()
    assert (out / "runs" / "point-0000" / "results.csv").read_text() == "kept"
    other = SweepFolder(out, ["plant.payload_mass"], "h2")
    with pytest.raises(ConfigError, match="holds another sweep"):
        other.open(resume=True)
    other.release()
    assert read_rows(out / "sweep.csv", ["plant.payload_mass"])[0].status == "complete"


def test_resume_salvages_a_killed_sweeps_rows(tmp_path):
    out = tmp_path / "s"
    debris = tmp_path / ".s.partial-999999"
    debris.mkdir()
    (debris / "sweep.json").write_text(json.dumps({"status": "running", "spec_hash": "h1"}))
    text = ",".join(sweep_columns(["plant.payload_mass"])) + "\n"
    text += ",".join(_row(2).cells(["plant.payload_mass"])) + "\n"
    text += ",".join(_row(3).cells(["plant.payload_mass"]))[:20]  # cut mid-row by the kill
    (debris / "sweep.csv").write_text(text)
    (debris / "runs" / "point-0002").mkdir(parents=True)
    (debris / "runs" / "point-0002" / "results.csv").write_text("from the killed sweep")
    folder = SweepFolder(out, ["plant.payload_mass"], "h1")
    assert list(folder.open(resume=True)) == [2]
    folder.commit({"status": "complete"})
    folder.release()
    assert not debris.exists() and not list(tmp_path.glob(".s.partial-*"))
    kept = out / "runs" / "point-0002" / "results.csv"
    assert kept.read_text() == "from the killed sweep"


def test_kept_runs_are_named_by_the_callers_function(tmp_path):
    def name(index, values):
        return f"mass-{values['plant.payload_mass']:g}"

    out = tmp_path / "s"
    folder = SweepFolder(out, ["plant.payload_mass"], "h1", run_name=name)
    folder.open()
    row = _row(1)
    folder.add(row, {"results.csv": b"a,b\n"})
    folder.commit({"status": "complete"})
    folder.release()
    assert row.run_dir == out / "runs" / "mass-4"
    assert (out / "runs" / "mass-4" / "results.csv").read_bytes() == b"a,b\n"
    again = SweepFolder(out, ["plant.payload_mass"], "h1", run_name=name)
    carried = again.open(resume=True)
    again.commit({"status": "complete"})
    again.release()
    assert carried[1].run_dir == out / "runs" / "mass-4"
    assert (out / "runs" / "mass-4" / "results.csv").read_bytes() == b"a,b\n"


def test_the_progress_line_counts_and_estimates():
    class Terminal(list):
        def isatty(self):
            return True

        def write(self, text):
            self.append(text)

        def flush(self):
            pass

    screen = Terminal()
    meter = SweepProgress(screen, total=4, carried=1)
    meter.update(_row(0))
    meter.update(_row(1, status="failed"))
    line = meter.line()
    assert "3/4 points" in line and "1 failed" in line and "1 resumed" in line
    assert "ETA 0:00:0" in line
    meter.close()
    assert screen[-1] == "\n"


def test_word_valued_axes_read_words():
    """states=true,observer: the state source named 'true', not a TOML boolean."""
    assert parse_axis("states=true,observer").values == ("true", "observer")
    assert parse_axis("master=jacobi,gauss-seidel").values == ("jacobi", "gauss-seidel")
    assert parse_axis("plant_modes=1,2").values == (1, 2)
    with pytest.raises(ConfigError, match="'false' not allowed; allowed: observer, true"):
        parse_axis("states=false")


# ------------------------------------------------------------------ bounds and stops
def _refused_quickly(action) -> ConfigError:
    """``action()`` raises ConfigError within 0.5 s and 10 MB of Python allocations."""
    import time
    import tracemalloc

    tracemalloc.start()
    started = time.perf_counter()
    try:
        with pytest.raises(ConfigError) as caught:
            action()
        seconds = time.perf_counter() - started
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert seconds < 0.5 and peak < 10e6, (seconds, peak)
    return caught.value


def test_a_sweep_above_the_bound_is_refused_before_a_point_is_made():
    from flexlink.orchestrator.sweep import MAX_POINTS

    assert MAX_POINTS == 100_000  # the bound the help and the README state
    grid = SweepSpec.from_text(["plant.payload_mass=1:2:1000", "controller.F3=1:2:1000"])
    assert grid.count() == 10**6
    problem = _refused_quickly(lambda: plan_sweep(grid)).problems[0]
    assert problem == ("the grid (plant.payload_mass x controller.F3: 1000 x 1000 values) "
                       "makes 1,000,000 points, above the bound of 100,000 (--max-points "
                       "1000000 raises it; every point is made and checked before anything "
                       "runs)")
    drawn = SweepSpec.from_text(["plant.payload_mass=1:2:3"], samples=10**12)
    problem = _refused_quickly(lambda: plan_sweep(drawn)).problems[0]
    assert problem.startswith("--samples 1000000000000: draws 1,000,000,000,000 points, "
                              "above the bound of 100,000 (--max-points 1000000000000")
    # One range alone is refused before its values are made.
    problem = _refused_quickly(lambda: parse_axis("plant.payload_mass=0:1:10000000000000"))
    assert "the range makes 10,000,000,000,000 points, above the bound of 100,000" in str(
        problem)
    # A larger bound lets them through; the bound itself is a sweep's size, not an axis's.
    assert parse_axis("plant.payload_mass=1:2:1001", max_points=1001).values[-1] == 2.0
    assert grid.problems(max_points=10**6) == []
    assert SweepSpec.from_text(["plant.payload_mass=1:2:3"], samples=MAX_POINTS).problems() \
        == []


class _StopAfter(StopRequest):
    """Notes SIGTERM once it has been asked ``checks`` times (a signal mid-planning)."""

    def __init__(self, checks: int) -> None:
        super().__init__()
        self.checks = checks

    def __bool__(self) -> bool:
        self.checks -= 1
        if self.checks < 0 and self.signum is None:
            self.note(signal.SIGTERM)
        return super().__bool__()


def test_planning_stops_at_the_next_point_after_a_signal():
    from flexlink.orchestrator.sweep import SweepStopped

    spec = SweepSpec.from_text(["plant.payload_mass=1:2:50"], base=ScenarioOptions(stop=0.1))
    with pytest.raises(SweepStopped) as caught:
        plan_sweep(spec, stop=_StopAfter(5))
    assert caught.value.signum == signal.SIGTERM and caught.value.checked == 5
    assert len(plan_sweep(spec, stop=StopRequest()).tasks) == 50
