"""The FMU binary's fast path (``fmus/status_shim.c``) changes speed, not behaviour.

With the fast path on (the default), the binary holds ``fmi2SetReal`` of finite
values into Real inputs and calls the slave's guarded methods directly for
``fmi2GetReal`` and ``fmi2DoStep``; with ``FLEXLINK_FMU_FAST_PATH=0`` every call
goes through pythonfmu's runtime. The expectation for each test here is the same
FMU with the fast path off (or a fresh instance), never a stored number.
"""

from __future__ import annotations

import math
import os
import sys
from contextlib import contextmanager

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from flexlink.profiles import paper_like_torque

from .helpers import Instance

STEP = 1e-3
OUTPUTS = ("theta", "q1", "q2", "theta_dot", "q1_dot", "q2_dot", "tip_deflection", "energy")


@contextmanager
def fast_path(on: bool):
    """``FLEXLINK_FMU_FAST_PATH`` for the instances made inside (read at fmi2Instantiate)."""
    before = os.environ.get("FLEXLINK_FMU_FAST_PATH")
    os.environ["FLEXLINK_FMU_FAST_PATH"] = "1" if on else "0"
    try:
        yield
    finally:
        if before is None:
            del os.environ["FLEXLINK_FMU_FAST_PATH"]
        else:
            os.environ["FLEXLINK_FMU_FAST_PATH"] = before


def plant(fmu, on: bool, name: str = "plant") -> Instance:
    with fast_path(on):
        inst = Instance(fmu, name)
    inst.initialize(n_modes=2)
    return inst


def run(inst: Instance, ks, torque=paper_like_torque, reads_per_step: int = 1) -> np.ndarray:
    """The master's cycle: set tau(t_k), read the outputs, step."""
    rows = []
    for k in ks:
        inst.set(tau=torque(k * STEP))
        for _ in range(reads_per_step):
            row = inst.get(*OUTPUTS)
        rows.append(row)
        inst.slave.doStep(k * STEP, STEP)
    rows.append(inst.get(*OUTPUTS))
    return np.array(rows)


def ports() -> dict:
    return sys.__dict__.get("_flexlink_fmu_ports", {})


def test_the_binary_takes_the_slave_only_with_the_fast_path_on(plant_fmu):
    ports().clear()
    slow = plant(plant_fmu, on=False)
    assert len(ports()) == 1  # left where the slave's __init__ put it
    ports().clear()
    fast = plant(plant_fmu, on=True)
    assert ports() == {}  # taken by fmi2Instantiate
    slow.free()
    fast.free()


def test_fast_and_slow_give_identical_outputs(plant_fmu):
    fast, slow = plant(plant_fmu, True, "fast"), plant(plant_fmu, False, "slow")
    # two reads per step: the cached vr list of fmi2GetReal is reused
    a = run(fast, range(300), reads_per_step=2)
    b = run(slow, range(300))
    fast.free()
    slow.free()
    np.testing.assert_array_equal(a, b)
    assert np.ptp(a[:, 0]) > 1e-3  # the link moved


def test_a_held_input_reads_back_and_is_in_the_fmu_state(plant_fmu):
    inst = plant(plant_fmu, True)
    run(inst, range(20))
    inst.set(tau=3.25)  # held by the binary ...
    assert inst.get("tau") == [3.25]  # ... handed over before the read
    state = inst.slave.getFMUstate()
    inst.set(tau=-7.0)
    inst.slave.setFMUstate(state)  # the held -7.0 is handed over, then rolled back
    assert inst.get("tau") == [3.25]
    inst.set(tau=1.5)
    state = inst.slave.getFMUstate()  # 1.5 handed over before the state is taken
    inst.set(tau=0.0)
    inst.slave.setFMUstate(state)
    assert inst.get("tau") == [1.5]
    inst.slave.freeFMUstate(state)
    inst.free()


def test_many_held_sets_keep_the_last_value(plant_fmu):
    """More sets than the binary holds (64) between two calls: the last one counts."""
    fast, slow = plant(plant_fmu, True, "fast"), plant(plant_fmu, False, "slow")
    for inst in (fast, slow):
        run(inst, range(10))
        for i in range(200):
            inst.set(tau=0.01 * i)
        inst.slave.doStep(10 * STEP, STEP)
    assert fast.get("tau") == [pytest.approx(1.99, abs=0)] == slow.get("tau")
    assert fast.get(*OUTPUTS) == slow.get(*OUTPUTS)
    fast.free()
    slow.free()


def _set_an_output(inst):
    inst.slave.setReal([inst.vr["theta"]], [0.1])


def _step(size):
    return lambda inst: inst.slave.doStep(5 * STEP, size)


#: A call that fails: what is done before it, the call, the slave's message.
FAILURES = {
    # an output is not held: its fmi2SetReal fails on the call itself, named
    "an output set": (None, _set_an_output, "theta is an output: it cannot be set"),
    "a non-finite input": (lambda inst: inst.set(tau=math.inf), _step(STEP),
                           "input tau = inf: must be finite"),
    "a negative step": (None, _step(-STEP),
                        "communication step size = -0.001: must be finite and > 0"),
}


@pytest.mark.parametrize("on", [True, False])
@pytest.mark.parametrize("case", list(FAILURES))
def test_a_failed_call_is_fmi2error_with_the_slaves_message(plant_fmu, on, case):
    before, call, message = FAILURES[case]
    inst = plant(plant_fmu, on)
    run(inst, range(5))
    if before is not None:
        before(inst)
    with pytest.raises(FMICallException) as err:
        call(inst)
    assert err.value.status == 3
    assert inst.messages[-1][0] == 3
    assert message in inst.messages[-1][1]
    inst.slave.freeInstance()


def test_reset_attaches_the_new_slave(plant_fmu):
    """pythonfmu answers fmi2Reset with a new slave: the binary follows it."""
    inst = plant(plant_fmu, True, "reset")
    first = run(inst, range(100))
    inst.set(tau=5.0)  # held, then forgotten by the reset
    inst.slave.reset()
    assert ports() == {}
    inst.initialize(n_modes=2)
    again = run(inst, range(100))
    inst.free()
    fresh = plant(plant_fmu, False, "fresh")
    expected = run(fresh, range(100))
    fresh.free()
    np.testing.assert_array_equal(first, expected)
    np.testing.assert_array_equal(again, expected)
