"""The Gauss-Seidel master against the reference runner, and its ordering."""

from __future__ import annotations

import time

import numpy as np
import pytest
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.orchestrator.master import CoSimulation, communication_points
from flexlink.orchestrator.reference import run_reference
from flexlink.orchestrator.system import preset


@pytest.mark.parametrize("step", [0.5e-3, 1e-3, 2e-3])
def test_cosimulation_equals_reference_runner(all_fmus, step):
    spec = preset("fsmc", "observer", 2, step=step, stop=1.0)
    cosim = CoSimulation(spec, all_fmus).run()
    reference = run_reference(spec)
    assert cosim.complete and reference.complete
    assert cosim.columns == reference.columns
    np.testing.assert_array_equal(cosim.time, reference.time)
    assert len(cosim.time) == round(1.0 / step) + 1
    assert np.abs(cosim.column("plant.theta")).max() > 0.05  # the arm moved
    np.testing.assert_allclose(cosim.values, reference.values, rtol=0, atol=1e-9)


def test_cosimulation_with_an_encoder_equals_reference_runner(all_fmus):
    """Plant -> sensor -> observer -> controller, quantised and noisy: bit for bit."""
    spec = preset("csmc", "observer", 2, stop=0.5, sensor="encoder")
    spec.instances["sensor"].parameters.update(counts_per_revolution=2048, noise_std=2e-4,
                                               seed=3, delay_steps=1)
    cosim = CoSimulation(spec, all_fmus).run()
    reference = run_reference(spec)
    assert cosim.complete and reference.complete
    assert cosim.columns == reference.columns
    assert cosim.columns.index("sensor.theta_measured") < cosim.columns.index(
        "observer.theta_hat")
    np.testing.assert_array_equal(cosim.values, reference.values)
    measured = cosim.column("sensor.theta_measured")
    assert np.abs(measured[1:] - cosim.column("plant.theta")[:-1]).max() < 2e-3


def test_torque_uses_the_states_of_the_same_instant(all_fmus):
    """Gauss-Seidel: tau(t_k) = CSMC(x(t_k)); a Jacobi master would give CSMC(x(t_k-1))."""
    spec = preset("csmc", "true", 1, stop=0.5)
    result = CoSimulation(spec, all_fmus).run()
    assert result.complete
    states = np.column_stack([result.column(f"plant.{n}")
                              for n in ("theta", "q1", "theta_dot", "q1_dot")])
    # The CSMC's boundary layer starts at its steady state, so a fresh core
    # computes the same torque from the same state at the same time.
    core = SlidingModeCore(SmcParameters(F3=12.5))
    same_instant = np.array([core.evaluate(t, x).tau for t, x in zip(result.time, states,
                                                                         strict=True)])
    previous = np.array([0.0] + [core.evaluate(t, x).tau for t, x in
                                 zip(result.time[1:], states[:-1], strict=True)])
    recorded = result.column("controller.tau")
    active = result.time >= 0.02
    np.testing.assert_allclose(recorded, same_instant, rtol=1e-12, atol=1e-9)
    assert np.abs(recorded - previous)[active].max() > 1.0  # the test can tell the two apart


def test_same_inputs_give_bit_identical_results(all_fmus):
    spec = preset("fsmc", "observer", 2, stop=0.3)
    first = CoSimulation(spec, all_fmus).run()
    second = CoSimulation(spec, all_fmus).run()
    assert np.array_equal(first.values, second.values)


def test_communication_points_land_on_stop():
    np.testing.assert_allclose(communication_points(1e-3, 0.0105)[-3:], [0.009, 0.010, 0.0105])
    assert len(communication_points(1e-3, 5.0)) == 5001
    assert communication_points(1e-3, 5.0)[-1] == 5.0


def test_instances_reused_after_reset_give_bit_identical_results(all_fmus):
    """fmi2Reset returns an instance to its state after instantiation, whatever it ran
    before (another payload, a run stopped half-way): the results equal a fresh run's."""
    import signal

    from flexlink.orchestrator.observers import Observer
    from flexlink.orchestrator.pool import InstancePool
    from flexlink.orchestrator.stopping import StopRequest

    spec = preset("fsmc", "observer", 2, stop=1.2)
    heavier = preset("fsmc", "observer", 2, stop=1.2)
    heavier.instances["plant"].parameters["payload_mass"] = 5.0
    fresh = CoSimulation(spec, all_fmus).run()

    class StopAfterFirstBlock(Observer):
        def __init__(self, request):
            self.request = request

        def block(self, times, values):
            self.request.note(signal.SIGINT)

    pool = InstancePool()
    other = CoSimulation(heavier, all_fmus).run(pool=pool)
    request = StopRequest()
    halted = CoSimulation(spec, all_fmus).run([StopAfterFirstBlock(request)], pool=pool,
                                              stop=request)
    again = CoSimulation(spec, all_fmus).run(pool=pool)
    assert other.complete and halted.status == "interrupted" and again.complete
    assert len(halted.time) < len(fresh.time)
    assert (pool.instantiated, pool.reused, len(pool)) == (3, 6, 3)
    assert not np.array_equal(other.values, fresh.values)
    assert np.array_equal(again.values, fresh.values)
    pool.close()
    assert len(pool) == 0


def test_a_failed_run_frees_its_instances_instead_of_keeping_them(all_fmus):
    from flexlink.orchestrator.pool import InstancePool

    spec = preset("csmc", "observer", 2, stop=0.2)
    spec.instances["controller"].parameters["F3"] = 1e4  # the observer diverges at 0.035 s
    pool = InstancePool()
    started = time.perf_counter()
    result = CoSimulation(spec, all_fmus).run(pool=pool)
    wall = time.perf_counter() - started
    assert result.status == "failed" and len(pool) == 0 and pool.instantiated == 3
    # its loop is timed up to the failure (35 steps of three FMUs), not reported as 0
    assert 0.0 < result.loop_time and result.startup_time + result.loop_time < wall


def test_a_terminated_instance_is_freed_without_a_second_terminate(all_fmus):
    """A pooled instance is terminated when its run ends; freeing it later must not call
    fmi2Terminate again (not allowed once terminated: the FMU would log an error)."""
    from flexlink.orchestrator.archive import open_fmu
    from flexlink.orchestrator.fmi import FmuInstance

    instance = FmuInstance("plant", open_fmu(all_fmus["plant"]))
    instance.setup(0.0, 1.0)
    instance.enter_initialization_mode()
    instance.exit_initialization_mode()
    instance.terminate()
    messages = instance.messages
    assert instance.free() == 0
    assert not [text for status, text in messages if status >= 3]
