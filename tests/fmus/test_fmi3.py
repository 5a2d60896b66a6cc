"""The FMI 3.0 FMUs: the same tables and cores as the FMI 2.0 ones, in FMI 3.0's terms.

Through fmpy (its ``FMU3Slave``, ``validate_fmu`` and ``simulate_fmu``): each FMI 3.0
FMU is valid, runs exactly as its FMI 2.0 twin, and follows the FMI 3.0
co-simulation state machine call by call. The expected table of allowed calls is
transcribed from the FMI 3.0 standard (section 4.2, the co-simulation state
machine, for an FMU without event mode, configuration mode or clocks), not from
the code; flexlink's one deviation is FMI 2.0's (inputs may be set in the error
state, to prepare a restart from a stored FMU state).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from flexlink.fmus.build import FMU_SPECS, cached_fmu
from flexlink.fmus.lifecycle import ALLOWED_STATES_3, STATE_LABELS_3, State
from flexlink.orchestrator.scenario import (
    ScenarioOptions,
    build_system,
    parameter_validators,
)
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

import flexlink
from flexlink.profiles import paper_like_torque

STEP = 1e-3

# columns: instantiated, initialization mode, step mode, terminated, error
FMI3_TABLE = {
    "fmi3EnterInitializationMode": "x....",
    "fmi3ExitInitializationMode":  ".x...",
    "fmi3DoStep":                  "..x..",
    "fmi3Terminate":               "..x..",
    "fmi3Reset":                   "xxxxx",
    "fmi3GetFloat64":              ".xxxx",
    "fmi3GetInt32":                ".xxxx",
    "fmi3GetBoolean":              ".xxxx",
    "fmi3GetString":               ".xxxx",
    "fmi3SetFloat64":              "xxx.d",
    "fmi3SetInt32":                "xxx.d",
    "fmi3SetBoolean":              "xxx.d",
    "fmi3SetString":               "xxx.d",
    "fmi3GetFMUState":             "xxxxx",
    "fmi3SetFMUState":             "xxxxx",
}
COLUMNS = (State.INSTANTIATED, State.INITIALIZATION_MODE, State.STEP_COMPLETE,
           State.TERMINATED, State.ERROR)


@pytest.fixture(scope="session")
def fmi3_fmus(fmu_cache) -> dict:
    """Every flexlink FMU as FMI 3.0, built from the current sources, by key."""
    return {key: cached_fmu(key, fmu_cache, fmi=3) for key in FMU_SPECS}


class Instance3:
    """An FMI 3.0 instance through fmpy, with its log messages."""

    def __init__(self, fmu, name: str = "fmi3") -> None:
        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=extract(str(fmu)),
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=name)
        sink = self.messages
        self.slave.instantiate(logMessage=lambda env, status, category, message: sink.append(
            (status, message.decode())))

    def status(self, call) -> int:
        try:
            call()
        except FMICallException as exc:
            return int(exc.status)
        return 0

    def into(self, state: State) -> None:
        """From a reset, drive the instance into ``state`` through allowed calls."""
        s = self.slave
        s.reset()
        if state is State.INSTANTIATED:
            return
        s.enterInitializationMode(startTime=0.0)
        if state is State.INITIALIZATION_MODE:
            return
        s.exitInitializationMode()
        s.doStep(0.0, STEP)
        if state is State.TERMINATED:
            s.terminate()
        elif state is State.ERROR:
            assert self.status(lambda: s.doStep(STEP, 0.0)) == 3  # a bad step size


def test_the_table_is_the_fmi3_table():
    assert set(ALLOWED_STATES_3) >= set(FMI3_TABLE)
    for call, row in FMI3_TABLE.items():
        expected = {s for s, mark in zip(COLUMNS, row, strict=True) if mark != "."}
        assert ALLOWED_STATES_3[call] == expected, call


@pytest.fixture(scope="module")
def plant3(fmi3_fmus):
    inst = Instance3(fmi3_fmus["plant"], "p3")
    yield inst
    inst.slave.freeInstance()


def _calls(inst: Instance3) -> dict:
    """One plausible call per FMI 3.0 function, each valid for its variables."""
    s, vr = inst.slave, inst.vr

    def set_state():
        state = s.getFMUState()
        s.setFMUState(state)
        s.freeFMUState(state)

    return {
        "fmi3EnterInitializationMode": lambda: s.enterInitializationMode(startTime=0.0),
        "fmi3ExitInitializationMode": s.exitInitializationMode,
        "fmi3DoStep": lambda: s.doStep(0.0, STEP),
        "fmi3Terminate": s.terminate,
        "fmi3Reset": s.reset,
        "fmi3GetFloat64": lambda: s.getFloat64([vr["theta"]]),
        "fmi3GetInt32": lambda: s.getInt32([vr["n_modes"]]),
        "fmi3GetBoolean": lambda: s.getBoolean([vr["centrifugal_stiffening"]]),
        "fmi3GetString": lambda: s.getString([]),
        "fmi3SetFloat64": lambda: s.setFloat64([vr["tau"]], [1.0]),
        # (the plant's only Int32 and Boolean variables are parameters)
        "fmi3SetInt32": lambda: s.setInt32([], []),
        "fmi3SetBoolean": lambda: s.setBoolean([], []),
        "fmi3SetString": lambda: s.setString([], []),
        "fmi3GetFMUState": lambda: s.freeFMUState(s.getFMUState()),
        "fmi3SetFMUState": set_state,
    }


@pytest.mark.parametrize("state", COLUMNS, ids=lambda s: s.value)
@pytest.mark.parametrize("call", sorted(FMI3_TABLE))
def test_a_call_is_refused_exactly_where_the_fmi3_table_says(plant3, state, call):
    plant3.into(state)
    before = len(plant3.messages)
    status = plant3.status(_calls(plant3)[call])
    said = [text for _, text in plant3.messages[before:]]
    refused = [m for m in said if "is not allowed in state" in m]
    if FMI3_TABLE[call][COLUMNS.index(state)] != ".":
        assert status <= 1 and not refused, said
    else:
        assert status == 3, said  # fmi3Error: the instance is still there
        label = STATE_LABELS_3[state]
        assert len(refused) == 1 and call in refused[0] and f"'{label}'" in refused[0]
        # the error state: no step until a state is restored or the instance reset
        assert plant3.status(lambda: plant3.slave.doStep(0.0, STEP)) == 3
        assert "failed earlier" in plant3.messages[-1][1]


def test_reset_after_an_error_starts_afresh_with_the_start_values(plant3):
    s, vr = plant3.slave, plant3.vr
    plant3.into(State.INITIALIZATION_MODE)
    s.setFloat64([vr["theta_start"]], [0.4])
    s.exitInitializationMode()
    assert s.getFloat64([vr["theta"]]) == [0.4]
    s.setFloat64([vr["tau"]], [math.nan])
    assert plant3.status(lambda: s.doStep(0.0, STEP)) == 3
    assert "input tau = nan" in plant3.messages[-1][1]
    s.reset()
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    assert s.getFloat64([vr["theta"]]) == [0.0]  # theta_start's start value again
    s.setFloat64([vr["tau"]], [50.0])
    s.doStep(0.0, STEP)
    assert s.getFloat64([vr["theta"]])[0] > 0.0


def test_calls_these_fmus_do_not_offer_are_errors_not_the_end_of_the_process(plant3):
    s, vr = plant3.slave, plant3.vr
    plant3.into(State.STEP_COMPLETE)
    for call, refused in (
            ("fmi3GetFloat32", lambda: s.getFloat32([vr["theta"]])),
            ("fmi3EnterEventMode", s.enterEventMode),
            ("fmi3GetOutputDerivatives", lambda: s.getOutputDerivatives([vr["theta"]], [1]))):
        assert plant3.status(refused) == 3, call
        assert call in plant3.messages[-1][1]
    assert plant3.status(lambda: s.getInt64([vr["n_modes"]])) == 3
    assert "n_modes is an Int32: read it with fmi3GetInt32" in plant3.messages[-1][1]


def test_the_independent_variable_reads_the_time_reached_and_cannot_be_set(plant3):
    """fmusim reads every declared variable after initialization, the independent
    ``time`` too: it is the communication point reached, in any list of Float64s."""
    s, vr = plant3.slave, plant3.vr
    assert vr["time"] == max(vr.values())  # declared after the table
    plant3.into(State.INITIALIZATION_MODE)
    assert s.getFloat64([vr["time"]]) == [0.0]
    s.exitInitializationMode()
    s.setFloat64([vr["tau"]], [50.0])
    s.doStep(0.0, STEP)
    s.doStep(STEP, STEP)
    time, theta, again = s.getFloat64([vr["time"], vr["theta"], vr["time"]])
    assert (time, again) == (2 * STEP, 2 * STEP) and theta > 0.0
    assert plant3.status(lambda: s.setFloat64([vr["time"]], [1.0])) == 3
    assert "time is the independent variable" in plant3.messages[-1][1]
    assert "cannot be set (tried 1.0)" in plant3.messages[-1][1]
    assert plant3.status(lambda: s.getInt32([vr["time"]])) == 3
    assert "time is a Float64: read it with fmi3GetFloat64" in plant3.messages[-1][1]


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_each_fmi3_fmu_is_valid_for_fmpy(fmi3_fmus, key):
    assert validate_fmu(str(fmi3_fmus[key])) == []
    md = read_model_description(str(fmi3_fmus[key]))
    assert md.fmiVersion == "3.0"
    types = {v.name: v.type for v in md.modelVariables}
    table = {v.name: v for v in FMU_SPECS[key].slave_class().VARIABLES}
    for name, var in table.items():
        assert types[name] == {"Real": "Float64", "Integer": "Int32"}.get(var.type, var.type)
    outputs = {u.variable.name: {d.name for d in u.dependencies or ()}
               for u in md.outputs}
    assert outputs == {v.name: set(v.depends_on) for v in table.values()
                       if v.causality == "output"}
    assert {u.variable.name for u in md.initialUnknowns} == set(outputs)


def _inputs(key: str, t: np.ndarray) -> dict[str, np.ndarray]:
    if key == "plant":
        return {"tau": np.array([paper_like_torque(x) for x in t])}
    if key in ("observer", "kalman_observer"):
        return {"tau": 2.0 * np.sin(5 * t), "theta": 0.1 * (1 - np.cos(5 * t))}
    if key == "encoder":
        return {"theta": 0.2 * np.sin(5 * t)}
    return {"theta": 0.2 * np.sin(5 * t), "q1": 1e-3 * np.sin(30 * t),
            "theta_dot": np.cos(5 * t), "q1_dot": 0.03 * np.cos(30 * t)}


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_simulate_fmu_gives_the_fmi2_twins_outputs_bit_for_bit(all_fmus, fmi3_fmus, key):
    from flexlink.orchestrator.system import TIME_STAMP_INPUTS

    variables = FMU_SPECS[key].slave_class().VARIABLES
    # the time stamps left at their start values: each input as of the FMU's own time
    inputs = [v.name for v in variables
              if v.causality == "input" and v.name not in TIME_STAMP_INPUTS]
    t = np.arange(0.0, 0.3 + STEP / 2, STEP)
    signals = _inputs(key, t)
    assert sorted(signals) == sorted(inputs)
    table = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in inputs])
    table["time"] = t
    for name in inputs:
        table[name] = signals[name]
    runs = [simulate_fmu(str(fmus[key]), stop_time=0.3, output_interval=STEP, input=table)
            for fmus in (all_fmus, fmi3_fmus)]
    outputs = [v.name for v in variables if v.causality == "output"]
    moving = 0
    for name in outputs:
        np.testing.assert_array_equal(runs[1][name], runs[0][name], err_msg=name)
        moving += np.ptp(runs[0][name]) > 0
    assert moving > 0  # the inputs drove the outputs: a comparison of something


def test_a_system_may_mix_fmi2_and_fmi3_fmus(all_fmus, fmi3_fmus):
    from flexlink.orchestrator.master import CoSimulation
    from flexlink.orchestrator.schedules import schedule_named

    spec, problems = build_system(ScenarioOptions(stop=0.3))
    assert not problems
    keys = sorted({i.fmu for i in spec.instances.values()})
    runs = {}
    for label, fmus in (("fmi2", all_fmus),
                        ("mixed", {**all_fmus, "plant": fmi3_fmus["plant"]})):
        sim = CoSimulation(spec, {k: fmus[k] for k in keys}, schedule_named("gauss-seidel"),
                           validators=parameter_validators(keys))
        result = sim.run()
        assert result.error is None
        runs[label] = result.values
    np.testing.assert_array_equal(runs["mixed"], runs["fmi2"])


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_the_default_job_writes_the_same_results_csv_in_either_standard(fmu_cache, monkeypatch,
                                                                       tmp_path, master):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    written = {}
    for fmi in (2, 3):
        flexlink.simulate(master=master, fmi=fmi, out=tmp_path / f"fmi{fmi}")
        written[fmi] = (tmp_path / f"fmi{fmi}" / "results.csv").read_bytes()
    assert len(written[2]) > 100_000 and written[3] == written[2]


def test_an_unknown_standard_is_refused_naming_the_allowed_ones():
    with pytest.raises(ValueError, match="fmi=4: allowed are 2 .FMI 2.0. and 3 .FMI 3.0."):
        flexlink.simulate(fmi=4)


@pytest.fixture(scope="module")
def exports(fmu_cache, tmp_path_factory):
    """``flexlink.export`` of the default loop in either standard."""
    import os

    old = os.environ.get("FLEXLINK_CACHE")
    os.environ["FLEXLINK_CACHE"] = str(fmu_cache)
    try:
        out = tmp_path_factory.mktemp("exports")
        return {fmi: (out / f"fmi{fmi}", flexlink.export(out / f"fmi{fmi}", fmi=fmi))
                for fmi in (2, 3)}
    finally:
        if old is None:
            del os.environ["FLEXLINK_CACHE"]
        else:
            os.environ["FLEXLINK_CACHE"] = old


def test_export_fmi3_writes_the_fmi3_fmus_and_the_same_references_without_an_ssp(exports):
    folder, written = exports[3]
    models = sorted(spec.model_identifier for spec in FMU_SPECS.values())
    assert "ssp" not in written and not list(folder.glob("*.ssp"))
    for model in models:
        assert read_model_description(str(folder / f"{model}.fmu")).fmiVersion == "3.0"
        for suffix in ("_in.csv", "_ref.csv", "_ref.opt"):  # the FMI 2.0 bundle's, exactly
            assert (folder / f"{model}{suffix}").read_bytes() == \
                (exports[2][0] / f"{model}{suffix}").read_bytes(), model + suffix
    readme = (folder / "README.md").read_text()
    assert "SSP 1.0" in readme and "SSP 2.0" in readme and "simulate_ssp" in readme
    assert "plant.theta" in readme  # the loop, for a host to wire up


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_fmpy_simulate_fmu_reproduces_each_fmi3_reference(exports, key):
    from flexlink.export import read_reference_run

    folder = exports[3][0]
    model = FMU_SPECS[key].model_identifier
    run = read_reference_run(folder, model)
    got = simulate_fmu(str(folder / f"{model}.fmu"), start_time=run.start_time,
                       stop_time=run.stop_time, output_interval=run.step_size,
                       input=run.inputs, output=run.output_names)
    assert len(got) == len(run.reference) == 5001
    for name in run.output_names:
        np.testing.assert_allclose(got[name], run.reference[name], rtol=0,
                                   atol=run.tolerance(name), err_msg=name)
        assert got[name][0] == run.reference[name][0], name


# --------------------------------------------------------------- a C host
_HOST3 = r"""#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi3Functions.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message) {
    printf("[%d] %s\n", (int)status, message);
}

/* host BINARY TOKEN RESOURCES [INPUT_VR VALUE OUTPUT_VR STEPS] */
int main(int argc, char** argv) {
    void* lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("dlopen failed: %s\n", dlerror()); return 2; }
#define GET(name) name##TYPE* name = (name##TYPE*)dlsym(lib, #name)
    GET(fmi3InstantiateCoSimulation); GET(fmi3EnterInitializationMode);
    GET(fmi3ExitInitializationMode); GET(fmi3SetFloat64); GET(fmi3GetFloat64); GET(fmi3DoStep);
    GET(fmi3Terminate); GET(fmi3FreeInstance);
    fmi3Instance c = fmi3InstantiateCoSimulation("host", argv[2], argv[3], fmi3False, fmi3False,
                                                 fmi3False, fmi3False, NULL, 0, NULL, logger,
                                                 NULL);
    if (!c) { printf("fmi3InstantiateCoSimulation returned NULL\n"); return 1; }
    if (argc == 8) {
        fmi3ValueReference in = atoi(argv[4]), out = atoi(argv[6]);
        fmi3Float64 u = atof(argv[5]), y = 0.0, last = 0.0;
        fmi3Boolean event, terminate, early;
        int steps = atoi(argv[7]), k, bad = 0;
        bad |= fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
        bad |= fmi3ExitInitializationMode(c);
        for (k = 0; k < steps; k++) {
            bad |= fmi3SetFloat64(c, &in, 1, &u, 1);
            bad |= fmi3DoStep(c, k * 1e-3, 1e-3, fmi3True, &event, &terminate, &early, &last);
        }
        bad |= fmi3GetFloat64(c, &out, 1, &y, 1);
        printf("output %.17g status %d last %.6g\n", y, bad, last);
        fmi3Terminate(c);
    }
    fmi3FreeInstance(c);
    return 0;
}
"""


@pytest.fixture(scope="module")
def c_host3(tmp_path_factory):
    import shutil
    import subprocess

    import fmpy

    if shutil.which("cc") is None:
        pytest.skip("needs a C compiler")
    folder = tmp_path_factory.mktemp("c-host3")
    (folder / "host.c").write_text(_HOST3)
    subprocess.run(["cc", "-O1", "-I", str(Path(fmpy.__file__).parent / "c-code"), "-o",
                    str(folder / "host"), str(folder / "host.c"), "-ldl"], check=True,
                   capture_output=True)
    return folder / "host"


def _in_c_host(host, fmu, env_changes: dict, *args: str):
    import os
    import subprocess

    from flexlink.orchestrator.archive import open_fmu

    archive = open_fmu(fmu)
    binary = Path(archive.unzipdir) / "binaries" / "x86_64-linux" / \
        f"{archive.model_identifier}.so"
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "FLEXLINK_LIBPYTHON")}
    return subprocess.run([str(host), str(binary), archive.description.guid,
                           str(Path(archive.unzipdir) / "resources") + "/", *args],
                          env={**env, **env_changes}, capture_output=True, text=True,
                          timeout=120)


def test_a_c_host_runs_an_fmi3_fmu_with_no_environment_lines_as_fmpy_does(c_host3,
                                                                          fmi3_fmus):
    from flexlink.orchestrator.archive import open_fmu
    from flexlink.orchestrator.fmi import open_instance

    variables = {v.name: v for v in open_fmu(fmi3_fmus["plant"]).description.modelVariables}
    tau_vr, theta_vr = variables["tau"].valueReference, variables["theta"].valueReference
    proc = _in_c_host(c_host3, fmi3_fmus["plant"], {}, str(tau_vr), "50", str(theta_vr), "300")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    words = proc.stdout.split()
    theta, status = float(words[words.index("output") + 1]), int(words[words.index("status") + 1])
    assert status == 0
    # the same FMU in this (Python) process, through the master's FMI boundary
    inst = open_instance("py", open_fmu(fmi3_fmus["plant"]))
    inst.setup(0.0, 1.0)
    inst.enter_initialization_mode()
    inst.exit_initialization_mode()
    write, tau = inst.writer(["tau"])
    read, out = inst.reader(["theta"])
    tau[0] = 50.0
    for k in range(300):
        write()
        inst.step(k * 1e-3, 1e-3)
    read()
    inst.free()
    assert theta == out[0] and theta > 0.01


def test_a_c_host_without_a_usable_python_gets_null_and_what_to_set(c_host3, fmi3_fmus,
                                                                     tmp_path):
    import shutil

    fmu = tmp_path / "FlexlinkEncoder.fmu"  # without its record of the building Python
    with zipfile.ZipFile(fmi3_fmus["encoder"]) as zin, zipfile.ZipFile(fmu, "w") as zout:
        for info in zin.infolist():
            if not info.filename.endswith("flexlink-python.txt"):
                zout.writestr(info, zin.read(info))
    assert shutil.which("cc")
    proc = _in_c_host(c_host3, fmu, {"FLEXLINK_LIBPYTHON": str(tmp_path / "nothing.so")})
    assert proc.returncode == 1, proc.stdout
    assert "returned NULL" in proc.stdout
    assert "[4] this FMU runs Python code and no libpython is loaded" in proc.stdout
    assert "FLEXLINK_LIBPYTHON=" in proc.stdout and "record" in proc.stdout


def test_a_sweep_of_fmi3_fmus_gives_the_rows_of_the_fmi2_sweep(fmu_cache, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    grid = {"controller": ["csmc", "fsmc"]}
    rows = {fmi: flexlink.sweep(grid, stop=0.2, workers=1, fmi=fmi) for fmi in (2, 3)}
    assert list(rows[3]["status"]) == ["complete", "complete"]
    timing = {"startup_time", "loop_time", "wall_time", "worker"}
    same = [c for c in rows[2].columns if c not in timing]
    assert "settling_time" in same or "max_abs_tip_deflection" in same
    assert rows[3][same].equals(rows[2][same])


def test_a_table_may_not_name_a_variable_as_the_independent_one():
    from flexlink.fmus.layout import INDEPENDENT_3, Layout
    from flexlink.fmus.table import Variable

    clash = (Variable(INDEPENDENT_3, "input", 0.0, "a clock input"),)
    with pytest.raises(TypeError, match="'time' is the name of the independent variable"):
        Layout(type("Clock", (), {}), clash, "fmi3", independent=INDEPENDENT_3)
    layout = Layout(type("Clock", (), {}), clash)  # FMI 2.0 declares no independent variable
    assert layout.of_type["Real"] == {0: "time"} and layout.names == ("time",)
