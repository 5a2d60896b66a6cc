"""Schedules and observers plug into the one execution loop."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import Summary, summarise
from flexlink.orchestrator.observers import Observer
from flexlink.orchestrator.schedules import Jacobi, Port, Schedule, schedule_named
from flexlink.orchestrator.system import preset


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
    spec = preset("csmc", "true", 1, stop=0.3)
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
    with pytest.raises(ValueError, match="master = 'parallel': allowed: gauss-seidel, jacobi"):
        schedule_named("parallel")


class _Inputs:
    """A participant that records the values each write hands it."""

    name = "p"

    def __init__(self):
        self.seen = []

    def writer(self, names):
        view = np.full(len(names), np.nan)
        return (lambda: self.seen.append(view.tolist())), view


@pytest.mark.parametrize("columns", [[3], [2, 3, 4], [5, 0, 3], [1, 2, 4]])
def test_a_writer_sets_the_inputs_from_their_columns_of_the_row(columns):
    participant = _Inputs()
    port = Port(participant, [], slice(0, 0), [], 0)
    set_from = port.writer([(f"u{i}", c, 0) for i, c in enumerate(columns)])
    for k in range(3):
        row = np.arange(6.0) + 10.0 * k
        set_from(row)
        assert participant.seen[-1] == [row[c] for c in columns]
    assert len(participant.seen) == 3
