"""The master's steps against an exact answer: a rigid rotation, theta = omega t."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.observers import Observer
from flexlink.orchestrator.system import apply_parameter, preset


@pytest.mark.parametrize(("step", "stop"), [(1e-3, 0.0105), (2e-3, 0.015), (0.1, 0.3)])
def test_every_step_including_a_shorter_last_one_has_its_exact_length(all_fmus, step, stop):
    """With no torque (the controller never switches on) and the modes at rest, the plant
    rotates rigidly: theta(t) = omega t exactly at every communication point, so a step
    of the wrong length (the last, shorter one included) shows in theta."""
    spec = preset("csmc", "true", 1, step=step, stop=stop)
    apply_parameter(spec, "plant", "theta_dot_start", 1.0)
    apply_parameter(spec, "controller", "t_on", 100.0)
    # without the observer: its design holds below 7.8 ms (a 0.1 s step is beyond it)
    del spec.instances["observer"]
    spec.connections = [c for c in spec.connections if "observer" not in
                        (c.source_instance, c.target_instance)]
    result = CoSimulation(spec, all_fmus).run()
    assert result.complete, result.error
    assert result.time[-1] == stop
    assert np.all(result.column("controller.tau") == 0.0)
    np.testing.assert_allclose(result.column("plant.theta"), result.time, rtol=0, atol=1e-12)
    assert result.column("plant.theta")[-1] == pytest.approx(stop, abs=1e-12)


def test_step_length_is_the_nominal_step_within_1e_9_relative():
    """FMUs cache per step length, so a step that rounding moved by less than 1e-9 of the
    step is passed as the step itself; anything further off is passed as it is."""
    from flexlink.orchestrator.master import step_length

    assert step_length(np.array([0.2, 0.30000000000000004]), 0, 0.1) == 0.1
    assert step_length(np.array([0.0, 0.1 + 5e-9]), 0, 0.1) == 0.1 + 5e-9
    assert step_length(np.array([0.0, 0.1 - 5e-9]), 0, 0.1) == 0.1 - 5e-9
    assert step_length(np.array([0.0, 0.05]), 0, 0.1) == 0.05


def _loop(stop: float = 0.3, params: dict | None = None):
    spec = preset("csmc", "true", 1, stop=stop)
    for (inst, name), value in (params or {}).items():
        apply_parameter(spec, inst, name, value)
    return spec


class _Blocks(Observer):
    """Keeps a copy of every block it is handed."""

    def __init__(self, on_block=None):
        self.blocks, self.on_block = [], on_block

    def block(self, times, values):
        self.blocks.append((times.copy(), values.copy()))
        if self.on_block is not None:
            self.on_block(sum(len(t) for t, _ in self.blocks))


def test_blocks_cover_every_point_once(all_fmus):
    seen = _Blocks()
    result = CoSimulation(_loop(stop=1.2), all_fmus).run([seen])
    assert result.complete
    assert [len(t) for t, _ in seen.blocks] == [500, 500, 201]  # blocks of 500 by default
    np.testing.assert_array_equal(np.concatenate([t for t, _ in seen.blocks]), result.time)
    np.testing.assert_array_equal(np.concatenate([v for _, v in seen.blocks]), result.values)
    assert 0.0 < result.startup_time and 0.0 < result.loop_time
    small = _Blocks()
    CoSimulation(_loop(stop=0.01), all_fmus).run([small], block=4)
    assert [len(t) for t, _ in small.blocks] == [4, 4, 3]


def test_a_failing_fmu_stops_the_run_with_its_error_and_the_good_points(all_fmus):
    """The paper's sliding-mode observer makes the one-mode CSMC loop diverge (README)."""
    spec = preset("csmc", "observer", 1, stop=0.1)
    apply_parameter(spec, "observer", "kind", "sliding-mode")
    result = CoSimulation(spec, all_fmus).run()
    assert not result.complete and not result.interrupted
    error = result.error
    assert error.instance == "observer" and error.time == result.time[-1]
    assert str(error).startswith(f"observer failed at t = {result.time[-1]:.6g} s: ")
    assert 0.02 < result.time[-1] < 0.05
    assert len(result.values) == len(result.time) and np.all(np.isfinite(result.values))


def test_a_failing_initialization_leaves_no_point(all_fmus):
    # A prior estimate this far off makes the observer's first correction (with the gain
    # of its start-up stage) leave its bound.
    result = CoSimulation(_loop(params={("observer", "theta_hat_start"): 100.0}),
                          all_fmus).run()
    assert result.error is not None and len(result.time) == 0 and len(result.values) == 0
    assert str(result.error) == (
        "observer failed at t = 0 s: fmi2ExitInitializationMode returned error: observer at "
        "t = 0 s: estimate q1_hat = -195.149 at t = 0 s left the divergence bound 1: the "
        "observer diverged")


def test_an_invalid_parameter_is_refused_before_anything_runs(all_fmus):
    with pytest.raises(ConfigError) as err:
        CoSimulation(_loop(params={("plant", "n_modes"): 3}), all_fmus)
    assert err.value.problems == ["plant.n_modes = 3: must be in [1, 2]"]


def test_ctrl_c_stops_between_steps_and_restores_the_handler(all_fmus):
    import signal

    before = signal.getsignal(signal.SIGINT)

    def interrupt(done):
        if done == 100:
            signal.raise_signal(signal.SIGINT)

    result = CoSimulation(_loop(), all_fmus).run([_Blocks(interrupt)], block=50)
    assert result.interrupted and result.error is None and not result.complete
    assert result.status == "interrupted" and result.stop_signal == signal.SIGINT
    assert len(result.time) == 100  # noted while the block is handed over: no more steps
    assert np.all(np.isfinite(result.values))
    assert signal.getsignal(signal.SIGINT) is before


@pytest.fixture(scope="module")
def nan_fmu(tmp_path_factory):
    """A pythonfmu FMU whose output y becomes NaN after 2 ms (tests/test_compliance.py)."""
    from pythonfmu.builder import FmuBuilder

    from ..test_compliance import _BROKEN_SLAVE

    root = tmp_path_factory.mktemp("nan")
    script = root / "ReturnsNaN.py"
    script.write_text(_BROKEN_SLAVE.format(mode="nan", name="ReturnsNaN"))
    return FmuBuilder.build_FMU(script, dest=root / "out")


def test_a_non_finite_output_stops_the_run_naming_the_variable(all_fmus, nan_fmu):
    from flexlink.orchestrator.system import parse_system

    spec = parse_system({
        "experiment": {"step": 1e-3, "stop": 0.01},
        "instances": {"plant": {"fmu": "plant"}, "bad": {"fmu": "nan"}},
        "connections": [{"from": "plant.theta", "to": "bad.u"},
                        {"from": "bad.y", "to": "plant.tau"}],
    })
    result = CoSimulation(spec, {**all_fmus, "nan": nan_fmu}).run()
    error = result.error
    assert error.instance == "bad" and error.call == "fmi2GetReal"
    assert str(error) == (f"bad failed at t = {error.time:.6g} s: fmi2GetReal returned a "
                          "non-finite output: bad.y = nan")
    assert 0.002 < error.time <= 0.004
    assert len(result.time) == round(error.time / 1e-3)  # the good points only
    assert np.all(np.isfinite(result.values))
