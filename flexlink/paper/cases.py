"""The paper's eight closed loops (section 5) and how they are run.

CSMC and FSMC, each on the observer's estimates and on the true states, on the
one-mode plant (the design model: "structured uncertainties", Figs. 4-11) and
on the two-mode plant ("unstructured uncertainties", Figs. 12-14); 1 ms, 5 s,
the plant at rest and the observer started from the paper's estimate.

Each case is an ordinary ``flexlink cosim run`` system (a preset), and its run
folder is an ordinary run folder (``results.csv``, ``summary.json``,
``config.toml``), so ``flexlink plot`` and ``flexlink cosim run --config``
work on any of them. :func:`run_cases` runs them as one sweep
(:func:`flexlink.orchestrator.sweep.run_sweep`, three axes: plant modes,
controller, states) on a local Dask cluster of worker processes or on the
cluster at ``--scheduler``, keeping each point's run folder.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from flexlink.orchestrator.stopping import StopRequest
from flexlink.orchestrator.system import CONTROLLERS, PLANT_MODES

__all__ = ["Case", "PAPER_CASES", "PAPER_STEP", "PAPER_STOP", "PAPER_INITIAL_ESTIMATE",
           "CaseRun", "run_cases", "sweep_spec"]

#: The paper's sampling period and simulated time [s] (section 5).
PAPER_STEP = 1e-3
PAPER_STOP = 5.0
#: The observer's initial estimate of [theta, q21, thetadot, q21dot] (section 5),
#: by observer parameter; the plant starts at rest.
PAPER_INITIAL_ESTIMATE = {"theta_hat_start": 0.1, "q1_hat_start": 0.004,
                          "theta_dot_hat_start": 0.2, "q1_dot_hat_start": 0.5}


@dataclass(frozen=True)
class Case:
    """One of the paper's closed loops.

    Attributes
    ----------
    controller : {"csmc", "fsmc"}
    states : {"observer", "true"}
        The controller reads the observer's estimates or the plant's states.
    plant_modes : {1, 2}
    """

    controller: str
    states: str
    plant_modes: int

    @property
    def name(self) -> str:
        """Folder name: ``csmc-observer-1mode``."""
        return f"{self.controller}-{self.states}-{self.plant_modes}mode"

    @property
    def label(self) -> str:
        """``CSMC, observer, 1 mode``."""
        states = "observer" if self.states == "observer" else "true states"
        modes = f"{self.plant_modes} mode{'s' if self.plant_modes != 1 else ''}"
        return f"{self.controller.upper()}, {states}, {modes}"


#: The eight cases, one-mode plant first.
PAPER_CASES: tuple[Case, ...] = tuple(
    Case(controller, states, modes)
    for modes in PLANT_MODES for controller in CONTROLLERS for states in ("true", "observer"))


@dataclass(frozen=True)
class CaseRun:
    """Where a case ran (its run folder, ``None`` if it has none) and how it ended
    (``complete``, ``failed``, ``error``)."""

    case: Case
    folder: Path | None
    status: str
    error: str | None = None


#: Reports each case as it ends (the CLI prints a line).
Progress = Callable[[CaseRun], None]


#: The sweep's axes, outermost first: its points come in the order of PAPER_CASES.
_AXES = ("plant_modes", "controller", "states")


def sweep_spec(cases: Sequence[Case], step: float = PAPER_STEP, stop: float = PAPER_STOP):
    """The sweep of ``cases``: the product of their plant modes, controllers and state
    sources (the paper's eight: a full grid), from the paper's initial estimate, with
    the ``paper`` design."""
    from flexlink.orchestrator.scenario import ScenarioOptions
    from flexlink.orchestrator.sweep import SweepSpec
    from flexlink.orchestrator.sweep.spec import axis_from_value

    order = {axis: [getattr(c, axis) for c in PAPER_CASES] for axis in _AXES}
    axes = tuple(axis_from_value(axis, sorted({getattr(c, axis) for c in cases},
                                              key=order[axis].index)) for axis in _AXES)
    params = tuple(f"observer.{name}={value!r}" for name, value in PAPER_INITIAL_ESTIMATE.items())
    # The paper's constants, whatever flexlink's default design (flexlink.designs).
    return SweepSpec(ScenarioOptions(step=step, stop=stop, params=params, design="paper"),
                     axes)


def run_cases(cases: Sequence[Case], sweep_dir: Path, *, scheduler: str | None = None,
              workers: int | None = None, progress: Progress | None = None,
              step: float = PAPER_STEP, stop: float = PAPER_STOP,
              stop_request: StopRequest | None = None) -> list[CaseRun]:
    """Run ``cases`` as one sweep into ``sweep_dir`` (``sweep.csv``, ``sweep.json``, and
    each case's run folder ``runs/<case.name>``, e.g. ``runs/csmc-true-1mode``).

    Parameters
    ----------
    cases : sequence of Case
        A full grid of plant modes x controllers x state sources (the paper's eight).
    sweep_dir : Path
        The sweep's folder, written as a unit.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``); default a local cluster.
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores).
    progress : callable, optional
        Called with each :class:`CaseRun` as it ends.
    step, stop : float
        Communication step and stop time [s].
    stop_request : StopRequest, optional
        Checked while the points run: a noted signal cancels the points not yet
        finished and ends the sweep with the rows so far. Without one, Ctrl-C is
        caught for the duration of the sweep.

    Returns
    -------
    list of CaseRun
        The cases that have a row, in the order of ``cases``.

    Raises
    ------
    ConfigError
        A bad ``cases`` grid, an unreachable scheduler, a ``sweep_dir`` in use.
    """
    import io

    from flexlink.orchestrator.sweep import run_sweep

    spec = sweep_spec(cases, step, stop)
    if len(spec.points()) != len(cases):
        raise ValueError(f"{len(cases)} cases do not form a grid of plant modes x "
                         "controllers x states")
    wanted = set(cases)

    def as_case(row) -> CaseRun:
        case = Case(row.values["controller"], row.values["states"],
                    int(row.values["plant_modes"]))
        return CaseRun(case, row.run_dir, row.status, row.error)

    def report(row) -> None:
        if progress is not None:
            progress(as_case(row))

    def run_name(index: int, values: dict) -> str:
        return Case(values["controller"], values["states"], int(values["plant_modes"])).name

    result = run_sweep(spec, out=Path(sweep_dir), scheduler=scheduler, workers=workers,
                       keep_runs=True, progress=io.StringIO(), stop=stop_request,
                       on_row=report, run_name=run_name)
    found = {ran.case: ran for ran in map(as_case, result.rows)}
    return [found[c] for c in cases if c in found and c in wanted]


def print_progress(ran: CaseRun) -> None:
    """A line per case on stderr."""
    note = f": {ran.error}" if ran.error else ""
    print(f"{ran.case.label:<28} {ran.status}{note}", file=sys.stderr)
