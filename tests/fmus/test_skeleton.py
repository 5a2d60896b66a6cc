"""The FMU skeleton: the FMI 2.0 state machine, fmi2Reset, the per-sample path.

The expected table of allowed calls is transcribed from the FMI 2.0 standard
(section 4.2.4, "State Machine of Calling Sequence from Master to Slave", the
co-simulation table), not from the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.build import FMU_SPECS
from flexlink.fmus.controllers import sliding
from flexlink.fmus.observer import luenberger
from flexlink.fmus.plant.slave import FlexlinkPlant
from flexlink.fmus.skeleton import ALLOWED_STATES, State, TableSlave
from fmpy.fmi1 import FMICallException

from flexlink.profiles import paper_like_torque

from .helpers import Instance

STEP = 1e-3

# columns: instantiated, initialization mode, step complete, terminated, error
# ("x": allowed by FMI 2.0; "d": flexlink's one deviation, setting inputs in the
# error state so that a master can prepare a restart from a stored FMU state)
FMI2_TABLE = {
    "fmi2SetupExperiment":         "x....",
    "fmi2EnterInitializationMode": "x....",
    "fmi2ExitInitializationMode":  ".x...",
    "fmi2DoStep":                  "..x..",
    "fmi2Terminate":               "..x..",
    "fmi2Reset":                   "xxxxx",
    "fmi2GetReal":                 ".xxxx",
    "fmi2GetInteger":              ".xxxx",
    "fmi2GetBoolean":              ".xxxx",
    "fmi2GetString":               ".xxxx",
    "fmi2SetReal":                 "xxx.d",
    "fmi2SetInteger":              "xxx.d",
    "fmi2SetBoolean":              "xxx.d",
    "fmi2SetString":               "xxx.d",
    "fmi2GetFMUstate":             "xxxxx",
    "fmi2SetFMUstate":             "xxxxx",
}
COLUMNS = (State.INSTANTIATED, State.INITIALIZATION_MODE, State.STEP_COMPLETE,
           State.TERMINATED, State.ERROR)


def test_table_is_the_fmi2_table():
    assert set(ALLOWED_STATES) == set(FMI2_TABLE)
    for call, row in FMI2_TABLE.items():
        expected = {s for s, mark in zip(COLUMNS, row, strict=True) if mark != "."}
        assert ALLOWED_STATES[call] == expected, call


def test_every_fmi_entry_point_is_guarded_and_slaves_cannot_override_one():
    guarded = {name: getattr(TableSlave, name).fmi_call
               for name in dir(TableSlave) if hasattr(getattr(TableSlave, name), "fmi_call")}
    assert set(guarded.values()) == set(FMI2_TABLE)
    for method in ("get_real", "set_real", "do_step", "_get_fmu_state", "exit_initialization_mode"):
        assert method in guarded
    for spec in FMU_SPECS.values():  # the four slaves use the skeleton's entry points
        cls = spec.slave_class()
        assert all(getattr(cls, m) is getattr(TableSlave, m) for m in guarded)
    with pytest.raises(TypeError, match="get_real"):
        type("Sneaky", (FlexlinkPlant,), {"get_real": lambda self, vrs: []})


def _plant_in(state: State) -> FlexlinkPlant:
    slave = FlexlinkPlant(instance_name="p")
    if state is State.INSTANTIATED:
        return slave
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    if state is not State.INITIALIZATION_MODE:
        assert slave.exit_initialization_mode() is True
        assert slave.do_step(0.0, STEP) is True
    if state is State.TERMINATED:
        slave.terminate()
    elif state is State.ERROR:
        assert slave.do_step(STEP, 0.0) is False  # a bad step size
    assert slave.state is state
    return slave


def _calls(slave: FlexlinkPlant) -> dict:
    """One plausible call per FMI function, each valid for its variables."""
    vr = slave._layout.index
    state = {}
    if slave.state is not State.INSTANTIATED:
        state = slave._get_fmu_state()
    return {
        "fmi2SetupExperiment": lambda: slave.setup_experiment(0.0, None, None),
        "fmi2EnterInitializationMode": slave.enter_initialization_mode,
        "fmi2ExitInitializationMode": slave.exit_initialization_mode,
        "fmi2DoStep": lambda: slave.do_step(slave.time, STEP),
        "fmi2Terminate": slave.terminate,
        "fmi2Reset": slave.reset,
        "fmi2GetReal": lambda: slave.get_real([vr["theta"]]),
        "fmi2GetInteger": lambda: slave.get_integer([vr["n_modes"]]),
        "fmi2GetBoolean": lambda: slave.get_boolean([vr["centrifugal_stiffening"]]),
        "fmi2GetString": lambda: slave.get_string([]),
        "fmi2SetReal": lambda: slave.set_real([vr["tau"]], [1.0]),
        # (the plant's only Integer and Boolean variables are parameters)
        "fmi2SetInteger": lambda: slave.set_integer([], []),
        "fmi2SetBoolean": lambda: slave.set_boolean([], []),
        "fmi2SetString": lambda: slave.set_string([], []),
        "fmi2GetFMUstate": slave._get_fmu_state,
        "fmi2SetFMUstate": lambda: slave._set_fmu_state(state or slave._get_fmu_state()),
    }


@pytest.mark.parametrize("state", COLUMNS, ids=lambda s: s.value)
@pytest.mark.parametrize("call", sorted(FMI2_TABLE))
def test_a_call_is_refused_exactly_where_the_table_says(state, call):
    slave = _plant_in(state)
    before = len(slave.log_queue)
    _calls(slave)[call]()
    said = [m.msg for m in slave.log_queue[before:]]
    refused = [m for m in said if "is not allowed in state" in m]
    allowed = FMI2_TABLE[call][COLUMNS.index(state)] != "."
    if allowed:
        assert not refused, said
    else:
        assert len(refused) == 1 and call in refused[0] and f"'{state.value}'" in refused[0]
        assert slave.state is State.ERROR


@pytest.mark.parametrize(("drive", "call", "state"), [
    (lambda s: None, "fmi2DoStep", "instantiated"),
    (lambda s: None, "fmi2GetReal", "instantiated"),
    (lambda s: s.slave.enterInitializationMode(), "fmi2EnterInitializationMode",
     "initialization mode"),
    (lambda s: s.initialize(), "fmi2SetupExperiment", "step complete"),
    (lambda s: s.initialize(), "fmi2ExitInitializationMode", "step complete"),
    (lambda s: (s.initialize(), s.slave.terminate()), "fmi2DoStep", "terminated"),
])
def test_forbidden_calls_through_fmpy_are_errors_naming_call_and_state(plant_fmu, drive, call,
                                                                        state):
    inst = Instance(plant_fmu, "sequence")
    drive(inst)
    do = {"fmi2DoStep": lambda: inst.slave.doStep(0.0, STEP),
          "fmi2GetReal": lambda: inst.get("theta"),
          "fmi2EnterInitializationMode": inst.slave.enterInitializationMode,
          "fmi2SetupExperiment": lambda: inst.slave.setupExperiment(startTime=0.0),
          "fmi2ExitInitializationMode": inst.slave.exitInitializationMode}[call]
    with pytest.raises(FMICallException) as err:
        do()
    assert err.value.status == 3  # fmi2Error: the instance is still there
    text = inst.messages[-1][1]
    assert f"{call} is not allowed in state '{state}'" in text, text
    with pytest.raises(FMICallException):  # after an error: no step until restored or reset
        inst.slave.doStep(0.0, STEP)
    assert "failed earlier" in inst.messages[-1][1]
    inst.slave.reset()  # fmi2Reset: a fresh start
    inst.initialize()
    inst.slave.doStep(0.0, STEP)
    inst.free()


def test_outputs_stay_readable_after_terminate(plant_fmu):
    inst = Instance(plant_fmu, "end")
    inst.initialize()
    for k in range(10):
        inst.set(tau=50.0)
        inst.slave.doStep(k * STEP, STEP)
    inst.slave.terminate()  # without a read after the last step
    theta = inst.get("theta")[0]
    assert theta > 0.0
    inst.slave.freeInstance()


# ------------------------------------------------------------------ reset
def _inputs_of(key: str):
    if key == "plant":
        return lambda t: [paper_like_torque(t), t]
    # the time stamps one step late: the hidden state holds the compensation too
    if key in ("observer", "kalman_observer"):
        return lambda t: [0.1 * (1 - math.cos(5 * t)), 2.0 * math.sin(5 * t), max(t - STEP, 0),
                          t + STEP, 0.0]
    if key == "encoder":
        return lambda t: [0.2 * math.sin(5 * t), t]
    return lambda t: [0.2 * math.sin(5 * t), 1e-3 * math.sin(30 * t), math.cos(5 * t),
                      0.03 * math.cos(30 * t), max(t - STEP, 0.0), 0.0]


#: A first run with other parameters than the run that is compared.
OTHER = {"plant": {"n_modes": 1, "payload_mass": 2.0, "theta_start": 0.3},
         "csmc": {"theta_d": 1.0, "eta": 3.0}, "fsmc": {"theta_d": 1.2, "v2_enabled": True},
         "observer": {"theta_hat_start": 0.0, "flex_pole_re": -200.0},
         "kalman_observer": {"theta_hat_start": 0.0, "process_noise_hub": 1e-4},
         "encoder": {"counts_per_revolution": 64, "noise_std": 1e-3, "seed": 5}}
N = 60


def _run(inst: Instance, key: str, params: dict) -> np.ndarray:
    variables = FMU_SPECS[key].slave_class().VARIABLES
    inputs = [v.name for v in variables if v.causality == "input"]
    outputs = [v.name for v in variables if v.causality == "output"]
    inputs_of = _inputs_of(key)
    inst.initialize(**params)
    rows = []
    for k in range(N):
        inst.slave.setReal([inst.vr[n] for n in inputs], inputs_of(k * STEP))
        rows.append(inst.get(*outputs))
        inst.slave.doStep(k * STEP, STEP)
    rows.append(inst.get(*outputs))
    return np.array(rows)


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_a_run_after_reset_equals_a_run_on_a_fresh_instance(all_fmus, key):
    reused = Instance(all_fmus[key], "reused")
    first = _run(reused, key, OTHER[key])
    reused.slave.terminate()
    reused.slave.reset()
    # start values are back: the parameters set for the first run are gone
    reused.slave.setupExperiment(startTime=0.0)
    reused.slave.enterInitializationMode()
    starts = {v.name: v.start for v in FMU_SPECS[key].slave_class().VARIABLES}
    for name in OTHER[key]:
        getter = {bool: reused.slave.getBoolean, int: reused.slave.getInteger,
                  float: reused.slave.getReal}[type(starts[name])]
        assert getter([reused.vr[name]])[0] == starts[name]
    reused.slave.reset()
    again = _run(reused, key, {})
    fresh = Instance(all_fmus[key], "fresh")
    expected = _run(fresh, key, {})
    reused.free()
    fresh.free()
    np.testing.assert_array_equal(again, expected)  # bit for bit
    assert np.max(np.abs(first - expected)) > 1e-6  # the first run was another run


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_reset_of_a_slave_object_is_exact(key):
    """The same for a caller that drives the slave object (pythonfmu's runtime is
    not involved): reset after a failed run, then a run equal to a fresh object's."""
    cls = FMU_SPECS[key].slave_class()
    index = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    inputs = [v.name for v in cls.VARIABLES if v.causality == "input"]
    outputs = [v.name for v in cls.VARIABLES if v.causality == "output" and v.type == "Real"]
    inputs_of = _inputs_of(key)

    def run(slave, n):
        slave.setup_experiment(0.0, None, None)
        slave.enter_initialization_mode()
        assert slave.exit_initialization_mode() is True
        rows = []
        for k in range(n):
            slave.set_real([index[i] for i in inputs], inputs_of(k * STEP))
            rows.append(slave.get_real([index[o] for o in outputs]))
            assert slave.do_step(k * STEP, STEP) is True
        return rows

    used = cls(instance_name="used")
    run(used, 30)
    used.set_real([index[inputs[0]]], [math.nan])
    used.do_step(30 * STEP, STEP)
    assert used.failed
    used.reset()
    assert used.state is State.INSTANTIATED and used.time == 0.0 and used.core is None
    np.testing.assert_array_equal(run(used, N), run(cls(instance_name="fresh"), N))


# --------------------------------------------------------- per-sample path
def _count(monkeypatch, cls, method: str) -> list[int]:
    calls = [0]
    original = getattr(cls, method)

    def counted(self, *args):
        calls[0] += 1
        return original(self, *args)

    monkeypatch.setattr(cls, method, counted)
    return calls


@pytest.mark.parametrize("key", ["csmc", "fsmc"])
def test_the_control_law_runs_once_per_sample(monkeypatch, key):
    """At the master's points t_k = k h (not the slave's accumulated time), the
    step reuses the evaluation the torque read made: one per sample."""
    evaluations = _count(monkeypatch, sliding.SlidingModeCore, "evaluate")
    cls = FMU_SPECS[key].slave_class()
    index = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    slave = cls(instance_name="c")
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    assert evaluations[0] == 1  # the outputs at the start
    n, inputs_of = 3000, _inputs_of(key)
    drift = 0
    for k in range(n):
        drift += slave.time != k * STEP
        slave.set_real([index[s] for s in ("theta", "q1", "theta_dot", "q1_dot")],
                       inputs_of(k * STEP)[:4])  # no time stamp
        slave.get_real([index["tau"]])
        slave.do_step(k * STEP, STEP)
    assert drift > 100  # the times really differ (a float-equality cache would miss)
    # one per sample, plus one when the first step latches s0 (s_n changes then)
    assert evaluations[0] == 1 + n + 1


def test_the_observer_corrects_once_per_sample(monkeypatch):
    corrections = _count(monkeypatch, luenberger.LuenbergerCore, "correct")
    cls = FMU_SPECS["observer"].slave_class()
    index = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    slave = cls(instance_name="o")
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    n, inputs_of = 500, _inputs_of("observer")
    out = [index[e] for e in ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat")]
    for k in range(n):
        theta, tau = inputs_of(k * STEP)[:2]  # no time stamp
        slave.set_real([index["theta"]], [theta])
        slave.get_real(out)
        slave.set_real([index["tau"]], [tau])
        slave.do_step(k * STEP, STEP)
    assert corrections[0] == 1 + n  # at the start, then one per sample
