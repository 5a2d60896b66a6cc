"""Schedules and observers plug into the one execution loop."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import Summary, summarise
from flexlink.orchestrator.observers import Observer
from flexlink.orchestrator.schedules import (
    GaussSeidel,
    Jacobi,
    Port,
    Schedule,
    StepThenPass,
    schedule_named,
)
from flexlink.orchestrator.system import drop_time_stamps, preset


class CountingObserver(Observer):
    """Counts the rows it is handed and checks they come in order."""

    def __init__(self):
        self.rows = 0
        self.last_time = -1.0
        self.finished = []

    def start(self, columns, grid):
        self.columns, self.points = columns, len(grid)

    def block(self, times, values):
        assert values.shape == (len(times), len(self.columns))
        assert times[0] > self.last_time
        self.rows += len(times)
        self.last_time = float(times[-1])

    def finish(self, result):
        self.finished.append(result.status)


class BackwardsJacobi(Schedule):
    """A test-only schedule: Jacobi, visiting the participants in reverse order. A
    Jacobi exchange does not depend on the order, so it must equal Jacobi bit for bit."""

    name = "backwards-jacobi"

    def order(self, spec, descriptions, sources=()):
        return [*sources, *reversed(list(spec.instances))]

    def bind(self, ports):
        super().bind(ports)
        self._writers = [port.writer(port.inputs) for port in self.ports]

    def initial_exchange(self, row, t):
        for _ in range(len(self.ports) + 1):
            for port in reversed(self.ports):
                port.read(row, t)
            for write in self._writers:
                write(row)

    def exchange(self, row, t, k):
        for port in reversed(self.ports):
            port.read(row, t)
        for write in self._writers:
            write(row)


def test_an_extra_observer_sees_every_point_once(all_fmus):
    spec = preset("fsmc", "observer", 2, stop=1.234)
    counter = CountingObserver()
    result = CoSimulation(spec, all_fmus).run([counter])
    assert result.complete
    assert counter.rows == counter.points == len(result.time) == 1235
    assert counter.last_time == 1.234
    assert counter.finished == ["complete"]


def test_an_extra_schedule_plugs_in(all_fmus):
    spec = preset("csmc", "true", 2, stop=0.3)
    ours = CoSimulation(spec, all_fmus, schedule=BackwardsJacobi()).run()
    jacobi = CoSimulation(spec, all_fmus, schedule=Jacobi()).run()
    assert ours.schedule == "backwards-jacobi" and jacobi.schedule == "jacobi"
    order = [ours.columns.index(c) for c in jacobi.columns]
    np.testing.assert_array_equal(ours.values[:, order], jacobi.values)


def test_jacobi_delays_the_torque_by_one_step(all_fmus):
    """Jacobi: the torque read at t_k is the CSMC's of the state read at t_k-1."""
    spec = drop_time_stamps(preset("csmc", "true", 1, stop=0.3))  # no compensation
    result = CoSimulation(spec, all_fmus, schedule=Jacobi()).run()
    states = np.column_stack([result.column(f"plant.{n}")
                              for n in ("theta", "q1", "theta_dot", "q1_dot")])
    core = SlidingModeCore(SmcParameters(F3=12.5))
    # After doStep(t_k-1) the controller reports the law at t_k of its held inputs x(t_k-1).
    delayed = np.array([core.evaluate(t, x).tau
                        for t, x in zip(result.time[1:], states[:-1], strict=True)])
    np.testing.assert_allclose(result.column("controller.tau")[1:], delayed,
                               rtol=1e-12, atol=1e-9)
    assert np.abs(delayed).max() > 10.0


def test_the_streamed_summary_equals_the_summary_of_the_recorded_run(all_fmus):
    spec = preset("fsmc", "observer", 2, stop=2.0)
    roles = roles_of(spec)
    streamed = Summary(roles, np.pi / 2)
    result = CoSimulation(spec, all_fmus).run([streamed])  # blocks of 500 points
    assert streamed.metrics == summarise(result, roles, np.pi / 2)
    assert streamed.metrics["max_abs_torque"] > 10.0


def test_schedules_by_name():
    assert schedule_named("jacobi").name == "jacobi"
    assert schedule_named("gauss-seidel").name == "gauss-seidel"
    assert schedule_named("step-then-pass").name == "step-then-pass"
    with pytest.raises(ValueError, match="master = 'parallel': allowed: gauss-seidel, jacobi, "
                                         "step-then-pass"):
        schedule_named("parallel")


class _Inputs:
    """A participant that records the values each write hands it."""

    name = "p"

    def __init__(self):
        self.seen = []

    def writer(self, names):
        view = np.full(len(names), np.nan)
        return (lambda: self.seen.append(view.tolist())), view


# one, two, a run, a few scattered (scalar copies), more in a few runs (slices), more in
# many runs (take)
@pytest.mark.parametrize("columns", [[3], [4, 1], [2, 3, 4], [5, 0, 3], [1, 2, 4],
                                     [0, 1, 2, 3, 4, 11], [0, 10, 11], [5, 0, 3, 1, 9],
                                     [0, 1, 2, 3, 4, 6, 7, 8, 10],
                                     [11, 0, 9, 2, 7, 4, 5, 1, 3]])
def test_a_writer_sets_the_inputs_from_their_columns_of_the_row(columns):
    participant = _Inputs()
    port = Port(participant, [], slice(0, 0), [], 0)
    set_from = port.writer([(f"u{i}", c, 0) for i, c in enumerate(columns)])
    for k in range(3):
        row = np.arange(12.0) + 100.0 * k
        set_from(row)
        assert participant.seen[-1] == [row[c] for c in columns]
    assert len(participant.seen) == 3


class _Relay:
    """A participant that outputs its input (direct feedthrough), or its own time if it
    has none, and records the input it held over each step."""

    def __init__(self, name: str, clock: bool = False) -> None:
        self.name, self.clock = name, clock
        self.time = 0.0
        self.u = np.zeros(1)
        self.y = np.zeros(1)
        self.held: list[float] = []

    def reader(self, names):
        def read():
            self.y[0] = self.time if self.clock else self.u[0]
        return read, self.y

    def writer(self, names):
        return (lambda: None), self.u

    def step(self, t, h):
        self.held.append(float(self.u[0]))
        self.time = t + h


def _run_chain(schedule: Schedule, points: int, h: float = 0.5):
    """Drive a ring a -> b -> c -> a (``a`` outputs its time) as the execution does;
    the input each participant held over each step."""
    a, b, c = _Relay("a", clock=True), _Relay("b"), _Relay("c")
    ports = [Port(a, ["y"], slice(0, 1), [("u", 2, 2)], 0),
             Port(b, ["y"], slice(1, 2), [("u", 0, 0)], 1),
             Port(c, ["y"], slice(2, 3), [("u", 1, 1)], 2)]
    schedule.bind(ports)
    row = np.zeros(3)
    schedule.initial_exchange(row, 0.0)
    for k in range(points):
        t = k * h
        schedule.exchange(row, t, k)
        if schedule.interleaved:
            schedule.step(t, h)
        else:
            for participant in (a, b, c):
                participant.step(t, h)
    return {p.name: np.array(p.held) for p in (a, b, c)}


@pytest.mark.parametrize("schedule, lags", [
    # steps of lag of the input held over t_k -> t_k+1 (the source's output of t_k-lag)
    (GaussSeidel(), {"b": 0, "c": 0, "a": 0}),
    # each feedthrough stage read after the step adds one: b 0, c 1, a 2
    (Jacobi(), {"b": 0, "c": 1, "a": 2}),
    # along the order one step early (t_k+1), against it (c -> a) the value of t_k
    (StepThenPass(), {"b": -1, "c": -1, "a": 0}),
])
def test_each_connection_lags_as_its_schedule_says(schedule, lags):
    h, points = 0.5, 8
    held = _run_chain(schedule, points, h)
    for name, lag in lags.items():
        expected = np.maximum(np.arange(points) - lag, 0) * h
        # the first points of a lagging input hold the consistent start values (0)
        np.testing.assert_array_equal(held[name], expected, err_msg=f"{name}, {schedule.name}")


def test_step_then_pass_on_true_states_is_the_gauss_seidel_loop(all_fmus):
    """On true states no connection of step-then-pass is late: the CSMC (constant k, so
    Phi does not depend on the state it is advanced with) gives the Gauss-Seidel run."""
    spec = preset("csmc", "true", 2, stop=0.5)
    ours = CoSimulation(spec, all_fmus, schedule=StepThenPass()).run()
    gauss_seidel = CoSimulation(preset("csmc", "true", 2, stop=0.5), all_fmus).run()
    assert ours.complete and ours.schedule == "step-then-pass"
    assert ours.columns == gauss_seidel.columns
    plant = [i for i, c in enumerate(ours.columns) if c.startswith(("plant.", "controller."))]
    np.testing.assert_array_equal(ours.values[:, plant], gauss_seidel.values[:, plant])
    assert np.abs(ours.column("controller.tau")).max() > 10.0


@pytest.mark.parametrize("stamped", [False, True])
def test_step_then_pass_gives_the_observer_the_measurement_one_step_early(stamped, all_fmus):
    """The observer steps t_k -> t_k+1 with theta(t_k+1). Without its time stamp the doStep
    corrects the estimate of t_k with it, predicts, and corrects again at t_k+1; with it
    the measurement waits for t_k+1: the current estimator of the Gauss-Seidel loop."""
    from flexlink.fmus.observer.luenberger import STARTUP_POLES, LuenbergerCore

    spec = preset("csmc", "observer", 1, stop=0.2)
    if not stamped:
        drop_time_stamps(spec)
    result = CoSimulation(spec, all_fmus, schedule=StepThenPass()).run()
    h = 1e-3
    theta, tau = result.column("plant.theta"), result.column("controller.tau")
    core = LuenbergerCore(initial_estimate=(0.1, 0.004, 0.2, 0.5), startup_poles=STARTUP_POLES)
    core.start(h, startup=True)
    expected = [core.correct(theta[0]).copy()]
    for k in range(len(theta) - 1):
        if not stamped:
            core.correct(theta[k + 1])  # the doStep's correction with the early measurement
        core.predict(tau[k], h, startup=(k + 1) * h < 0.02 - 1e-9)
        expected.append(core.correct(theta[k + 1]).copy())
    estimates = np.column_stack([result.column(f"observer.{n}") for n in
                                 ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat")])
    np.testing.assert_allclose(estimates, np.array(expected), rtol=1e-9, atol=1e-12)
