"""Every FMU: instances side by side, FMU state rollback, memory over many instances.

"Correct" means equal to the same slave class driven directly in Python (no FMI,
no ctypes, no pythonfmu runtime), with the same parameters and the same calls.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from flexlink.fmus.build import FMU_SPECS
from fmpy.fmi1 import FMICallException
from pythonfmu import Fmi2Slave

from flexlink.profiles import paper_like_torque

from .helpers import Instance

STEP = 1e-3
N = 100  # 0.1 s: past the controllers' switch-on at 0.02 s


def _states(t: float, scale: float) -> list[float]:
    return [scale * 0.2 * math.sin(5 * t), scale * 1e-3 * math.sin(30 * t),
            scale * math.cos(5 * t), scale * 0.03 * math.cos(30 * t)]


#: Per FMU: two parameter sets and two input histories (instance A, instance B). The time
#: stamps: A's inputs are of its own time, B's one step late (its hidden state then holds
#: the late measurement's correction or the controller's prediction too).
CASES = {
    "plant": (({"n_modes": 2}, lambda t: [paper_like_torque(t), t]),
              ({"n_modes": 1, "payload_mass": 2.0},
               lambda t: [-0.5 * paper_like_torque(t), t + STEP])),
    "csmc": (({}, lambda t: [*_states(t, 1.0), t, 0.0]),
             ({"theta_d": 1.0}, lambda t: [*_states(t, -0.5), max(t - STEP, 0.0), STEP])),
    "fsmc": (({}, lambda t: [*_states(t, 1.0), t, 0.0]),
             ({"theta_d": 1.2, "v2_enabled": True},
              lambda t: [*_states(t, 0.7), max(t - STEP, 0.0), 0.0])),
    "observer": (({}, lambda t: [0.1 * (1 - math.cos(5 * t)), 2.0 * math.sin(5 * t), t, t,
                                 0.0]),
                 ({"theta_hat_start": 0.0, "flex_pole_re": -200.0},
                  lambda t: [-0.05 * math.sin(8 * t), -1.0 * math.cos(3 * t),
                             max(t - STEP, 0.0), t + STEP, 0.0])),
    "kalman_observer": (({}, lambda t: [0.1 * (1 - math.cos(5 * t)), 2.0 * math.sin(5 * t), t,
                                        t, 0.0]),
                        ({"theta_hat_start": 0.0, "model_modes": 1},
                         lambda t: [-0.05 * math.sin(8 * t), -1.0 * math.cos(3 * t),
                                    max(t - STEP, 0.0), t + STEP, 0.0])),
    # B's hidden state is the noise's sample index and the delayed acquisition
    "encoder": (({}, lambda t: [1.2 * math.sin(3 * t), t]),
                ({"counts_per_revolution": 1024, "noise_std": 1e-3, "seed": 9, "delay_steps": 1},
                 lambda t: [-0.8 * math.sin(5 * t), t])),
}


def _io(key: str):
    variables = FMU_SPECS[key].slave_class().VARIABLES
    inputs = [v.name for v in variables if v.causality == "input"]
    outputs = [v.name for v in variables if v.causality == "output" and v.type == "Real"]
    return inputs, outputs


def _direct(key: str, params: dict, inputs_of, n: int = N) -> np.ndarray:
    """The slave class itself, called the way the FMI calls call it."""
    cls = FMU_SPECS[key].slave_class()
    slave = cls(instance_name="direct")
    index = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    types = {v.name: v.type for v in cls.VARIABLES}
    inputs, outputs = _io(key)
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    for name, value in params.items():
        setter = {"Real": slave.set_real, "Integer": slave.set_integer,
                  "Boolean": slave.set_boolean}[types[name]]
        setter([index[name]], [value])
    assert slave.exit_initialization_mode() is True
    rows = []
    for k in range(n):
        t = k * STEP
        slave.set_real([index[i] for i in inputs], inputs_of(t))
        rows.append(slave.get_real([index[o] for o in outputs]))
        assert slave.do_step(t, STEP) is True
    assert not slave.failed
    return np.array(rows)


def _fmu_step(inst: Instance, key: str, inputs_of, t: float) -> list[float]:
    inputs, outputs = _io(key)
    inst.slave.setReal([inst.vr[i] for i in inputs], inputs_of(t))
    row = inst.get(*outputs)
    inst.slave.doStep(t, STEP)
    return row


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_two_instances_side_by_side_are_independent_and_correct(all_fmus, key):
    (params_a, in_a), (params_b, in_b) = CASES[key]
    expected_a, expected_b = _direct(key, params_a, in_a), _direct(key, params_b, in_b)
    a, b = Instance(all_fmus[key], "A"), Instance(all_fmus[key], "B")
    a.initialize(**params_a)
    b.initialize(**params_b)
    rows_a, rows_b = [], []
    for k in range(N):
        t = k * STEP
        if k < 60:
            rows_a.append(_fmu_step(a, key, in_a, t))
        elif k == 60:
            a.free()  # B goes on alone after A is gone
        rows_b.append(_fmu_step(b, key, in_b, t))
    b.free()
    np.testing.assert_array_equal(np.array(rows_a), expected_a[:60])
    np.testing.assert_array_equal(np.array(rows_b), expected_b)
    # the two runs really differ: equality above is not a shared result
    assert np.max(np.abs(expected_a[:60] - expected_b[:60])) > 1e-3
    assert np.all(np.isfinite(expected_b))


def _internal_state_only_in_variables(slave) -> dict:
    """What pythonfmu's default state would keep: the variables, not the core."""
    cls = type(slave)
    return {v.name: getattr(slave, v.name) for v in cls.VARIABLES
            if not isinstance(getattr(cls, v.name, None), property)}


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_fmu_state_rollback(all_fmus, descriptions, key):
    """Save, step, restore, step again gives the same result (fmpy's get/setFMUstate),
    and restoring the variables alone would not: the cores' state is in the FMU state."""
    assert descriptions[key].coSimulation.canGetAndSetFMUstate is True
    assert descriptions[key].coSimulation.canBeInstantiatedOnlyOncePerProcess is False
    params, inputs_of = CASES[key][1]
    inst = Instance(all_fmus[key], "rollback")
    inst.initialize(**params)
    for k in range(40):
        _fmu_step(inst, key, inputs_of, k * STEP)
    state = inst.slave.getFMUstate()
    first = np.array([_fmu_step(inst, key, inputs_of, k * STEP) for k in range(40, 80)])
    for _ in range(2):  # one state, restored twice
        inst.slave.setFMUstate(state)
        again = np.array([_fmu_step(inst, key, inputs_of, k * STEP) for k in range(40, 80)])
        np.testing.assert_array_equal(again, first)
    inst.slave.freeFMUstate(state)
    inst.free()
    assert np.max(np.abs(first[-1] - first[0])) > 1e-4  # the state moved in between

    # Negative control, on the slave class directly: variables only is not enough.
    cls = FMU_SPECS[key].slave_class()
    index = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    slave = cls(instance_name="control")
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    for name, value in params.items():
        {bool: slave.set_boolean, int: slave.set_integer, float: slave.set_real}[type(value)](
            [index[name]], [value])
    slave.exit_initialization_mode()
    inputs, outputs = _io(key)

    def run(ks):
        rows = []
        for k in ks:
            slave.set_real([index[i] for i in inputs], inputs_of(k * STEP))
            rows.append(slave.get_real([index[o] for o in outputs]))
            slave.do_step(k * STEP, STEP)
        return np.array(rows)

    run(range(40))
    saved, full = _internal_state_only_in_variables(slave), slave._get_fmu_state()
    reference = run(range(40, 80))
    np.testing.assert_array_equal(reference, first)
    for name, value in saved.items():
        setattr(slave, name, value)
    wrong = run(range(40, 80))
    if key == "csmc":
        # The CSMC's k = eta + F3 is constant: Phi stays at its steady state k / lambda,
        # so this controller has no hidden state that moves (the FSMC's Phi does).
        assert np.all(reference[:, outputs.index("phi")] == reference[0, outputs.index("phi")])
    else:
        assert np.max(np.abs(wrong - reference)) > 1e-9
    slave._set_fmu_state(full)
    np.testing.assert_array_equal(run(range(40, 80)), reference)
    assert Fmi2Slave._get_fmu_state is not type(slave)._get_fmu_state


def test_state_restores_an_instance_after_an_error(all_fmus):
    """FMI 2.0: after fmi2Error a master may go back to a stored state."""
    params, inputs_of = CASES["plant"][0]
    inst = Instance(all_fmus["plant"], "after-error")
    inst.initialize(**params)
    for k in range(30):
        _fmu_step(inst, "plant", inputs_of, k * STEP)
    state = inst.slave.getFMUstate()
    expected = np.array([_fmu_step(inst, "plant", inputs_of, k * STEP) for k in range(30, 40)])
    inst.slave.setFMUstate(state)
    inst.slave.setReal([inst.vr["tau"]], [math.nan])
    with pytest.raises(FMICallException) as err:
        inst.slave.doStep(30 * STEP, STEP)
    assert err.value.status == 3  # fmi2Error
    assert "input tau = nan: must be finite" in inst.messages[-1][1]
    inst.slave.setReal([inst.vr["tau"]], [1.0])
    with pytest.raises(FMICallException):
        inst.slave.doStep(30 * STEP, STEP)  # the instance refuses to go on ...
    inst.slave.setFMUstate(state)  # ... until it is rolled back
    got = np.array([_fmu_step(inst, "plant", inputs_of, k * STEP) for k in range(30, 40)])
    np.testing.assert_array_equal(got, expected)
    inst.slave.freeFMUstate(state)
    inst.free()


_MEMORY_SCRIPT = r"""
import json, os, sys
from fmpy import extract
from tests.fmus.helpers import Instance

def rss_mb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

def cycle(fmu, unzipdir):
    inst = Instance(fmu, "cycle", unzipdir=unzipdir)
    inst.initialize()
    inst.slave.doStep(0.0, 1e-3)
    inst.free()

growth = {}
for key, fmu in json.loads(sys.argv[1]).items():
    unzipdir = extract(fmu)
    for _ in range(5):  # warm-up: imports, caches, allocator pools
        cycle(fmu, unzipdir)
    before = rss_mb()
    for _ in range(int(sys.argv[2])):
        cycle(fmu, unzipdir)
    growth[key] = rss_mb() - before
print(json.dumps(growth))
"""


def test_200_instantiate_free_cycles_grow_the_process_by_less_than_20_mb(all_fmus):
    root = Path(__file__).resolve().parents[2]
    fmus = {k: str(p) for k, p in all_fmus.items()}
    proc = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, json.dumps(fmus), "200"],
                          cwd=root, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    growth = json.loads(proc.stdout.strip().splitlines()[-1])
    print("RSS growth over 200 cycles [MB]:", growth)
    assert set(growth) == set(FMU_SPECS)
    for key, mb in growth.items():
        assert mb < 20.0, f"{key}: {mb:.1f} MB"
