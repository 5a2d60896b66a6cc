"""flexlink from Python: run the closed loop, export it, sweep it (for notebooks).

The functions take the options of the command line as keyword arguments and go
through the same code (:func:`~flexlink.orchestrator.scenario.simulation_for`,
:func:`~flexlink.orchestrator.job.run_in_folder`), so ``flexlink.simulate(stop=2.0)``
runs exactly the system ``flexlink cosim run --stop 2`` runs and its summary holds
the same numbers::

    import flexlink

    result = flexlink.simulate(controller="csmc", stop=2.0)
    result.summary["settling_time"]      # what summary.json holds
    frame = result.to_pandas()           # the signals, indexed by time [s]
    figure = result.plot()               # hub angle, tip deflection, torque

Bad input raises :class:`~flexlink.orchestrator.errors.ConfigError` (a
``ValueError``) naming every wrong argument, its value and what is allowed.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flexlink.orchestrator.errors import ConfigError, shown
from flexlink.orchestrator.sizes import MAX_OUTPUT
from flexlink.orchestrator.system import (
    CONTROLLERS,
    DEFAULT_SCENARIO,
    PLANT_MODES,
    SENSORS,
    STATE_SOURCES,
    SystemSpec,
)

if TYPE_CHECKING:
    import pandas
    from matplotlib.figure import Figure

    from flexlink.orchestrator.job import JobOutcome
    from flexlink.orchestrator.scenario import ScenarioOptions

__all__ = ["simulate", "export", "sweep", "SimulationResult", "ConfigError"]

#: What a parameter may be given as (``params``).
Params = Mapping[str, Any] | Sequence[str]


@dataclass
class SimulationResult:
    """One run of the closed loop: its summary and its signals.

    Attributes
    ----------
    summary : dict
        What ``summary.json`` holds: the metrics (``settling_time`` [s] and
        ``settling``, ``overshoot`` [%], ``max_abs_tip_deflection`` [m],
        ``max_abs_torque`` [N m], ...), how the run ended (``status``,
        ``error``), what ran (``controller``, ``states``, ``plant_modes``,
        ``sensor``, ``observer_kind``, ``design``, ``master``, ``step``), the
        parameters an option bound (``implicit_parameters``) and the diagnostic
        instances that failed while the loop went on (``failed_instances``).
    system : SystemSpec
        The system that ran, every parameter bound (``config.toml``).
    folder : Path or None
        The run folder (``config.toml``, ``results.csv``, ``summary.json``), when
        :func:`simulate` was given ``out``; ``None`` otherwise (nothing was kept).
    time : numpy.ndarray
        The communication points reached [s].
    columns : list of str
        ``instance.variable`` of every signal, in the column order of ``results.csv``.
    values : numpy.ndarray
        Shape ``(len(time), len(columns))``, SI units.
    """

    summary: dict[str, Any]
    system: SystemSpec
    folder: Path | None
    time: np.ndarray
    columns: list[str]
    values: np.ndarray = field(repr=False)

    def __repr__(self) -> str:
        s = self.summary
        return (f"SimulationResult(status={self.status!r}, controller={s.get('controller')!r}, "
                f"states={s.get('states')!r}, settling_time={s.get('settling_time')!r}, "
                f"points={len(self.time)}, folder={self.folder!r})")

    @property
    def status(self) -> str:
        """``complete``, ``failed`` (an FMU failed: see ``summary["error"]``),
        ``interrupted`` or ``terminated``."""
        return str(self.summary["status"])

    def to_pandas(self) -> pandas.DataFrame:
        """The signals as a DataFrame: one row per communication point, indexed by
        ``time`` [s], one column per ``instance.variable`` (SI units, as in
        ``results.csv``).

        Returns
        -------
        pandas.DataFrame
        """
        import pandas as pd

        return pd.DataFrame(self.values, index=pd.Index(self.time, name="time"),
                            columns=list(self.columns))

    def plot(self) -> Figure:
        """The main signals against time: the hub angle with the set-point and its 2 %
        band, the tip deflection [mm] and the hub torque [N m] (the panels of
        ``flexlink plot``).

        Returns
        -------
        matplotlib.figure.Figure
            Not attached to pyplot: a notebook shows it as the cell's value; save it
            with ``figure.savefig(path)``.
        """
        from flexlink.orchestrator.job import roles_of
        from flexlink.paper.panels import (
            HUB_ANGLE,
            SOLID,
            TIP_DEFLECTION,
            TORQUE,
            Curve,
            draw_quantity,
            new_figure,
        )
        from flexlink.paper.run_data import RunData

        run = RunData(self.folder or Path("<memory>"), self.time,
                      {c: self.values[:, i] for i, c in enumerate(self.columns)},
                      roles_of(self.system), self.system, self.summary)
        quantities = [q for q in (HUB_ANGLE, TIP_DEFLECTION, TORQUE)
                      if run.has(q.role, q.variable)]
        fig, axes = new_figure(max(len(quantities), 1), 1, height=2.6)
        curve = Curve(run, run.describe(), SOLID)
        for ax, quantity in zip(axes[:, 0], quantities, strict=False):
            draw_quantity(ax, quantity, [curve],
                          theta_d=run.theta_d if quantity is HUB_ANGLE else None)
        title = f"{run.describe()}, {self.summary['master']} master, step " \
                f"{self.summary['step']:g} s"
        if self.status != "complete":
            title += f" ({self.status})"
        fig.suptitle(title)
        return fig


def _scenario(*, controller: str | None, states: str | None, plant_modes: int | None,
              sensor: str | None, master: str, step: float | None, stop: float | None,
              theta_d: float | None, params: Params | None, config: str | os.PathLike | None,
              system: Mapping[str, Any] | SystemSpec | None,
              design: str | None = None, fmi: int = 2) -> ScenarioOptions:
    """The keyword arguments as :class:`ScenarioOptions` (spelled as Python), after
    checking what the command line's click choices check there.

    Raises
    ------
    ConfigError
        Every argument that is not one of its allowed values or not a number.
    """
    from flexlink.designs import DESIGNS
    from flexlink.orchestrator.scenario import ScenarioOptions
    from flexlink.orchestrator.schedules import SCHEDULES

    problems: list[str] = []
    for name, value, allowed in (("controller", controller, CONTROLLERS),
                                 ("states", states, STATE_SOURCES),
                                 ("plant_modes", plant_modes, PLANT_MODES),
                                 ("sensor", sensor, SENSORS),
                                 ("master", master, tuple(SCHEDULES)),
                                 ("design", design, tuple(DESIGNS))):
        if value is not None and (value not in allowed or isinstance(value, bool)):
            problems.append(f"{name}={shown(value)}: allowed: "
                            f"{', '.join(map(repr, allowed))}")
    numbers = {}
    for name, value in (("step", step), ("stop", stop), ("theta_d", theta_d)):
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            problems.append(f"{name}={shown(value)}: must be a number")
        else:
            numbers[name] = float(value)
    texts = _param_texts(params, problems)
    if config is not None and system is not None:
        problems.append("config and system: give the system once (a TOML file or a mapping)")
    if isinstance(system, SystemSpec):
        system = system.to_dict()
    elif system is not None and not isinstance(system, Mapping):
        problems.append(f"system={shown(system)}: must be a mapping in the layout of a "
                        "--config file (or a SystemSpec)")
    if problems:
        raise ConfigError(problems)
    return ScenarioOptions(
        controller=controller, states=states, plant_modes=plant_modes, sensor=sensor,
        step=numbers.get("step"), stop=numbers.get("stop"), theta_d=numbers.get("theta_d"),
        master=master, params=texts, config=Path(config) if config is not None else None,
        system=system, design=design, spelling="python", fmi=fmi)


def _param_texts(params: Params | None, problems: list[str]) -> tuple[str, ...]:
    """``params`` as ``--param`` texts: a mapping ``{"plant.n_modes": 1}`` (values
    written as TOML, which reads them back exactly) or ``INSTANCE.NAME=VALUE`` strings."""
    from flexlink.orchestrator.system import _toml_value

    if params is None:
        return ()
    if isinstance(params, str):
        return (params,)
    if not isinstance(params, Mapping):
        if all(isinstance(p, str) for p in params):
            return tuple(params)
        problems.append(f"params={shown(params)}: must be a mapping {{'INSTANCE.NAME': "
                        "value}} or a list of 'INSTANCE.NAME=VALUE' strings")
        return ()
    texts = []
    for key, value in params.items():
        if not isinstance(key, str) or key.count(".") != 1 or not all(key.split(".")):
            problems.append(f"params[{shown(key)}]: a key must be 'INSTANCE.NAME' "
                            "(e.g. 'plant.payload_mass')")
            continue
        if isinstance(value, np.generic):
            value = value.item()
        if not isinstance(value, (bool, int, float, str)):
            problems.append(f"params[{key!r}]={shown(value)}: must be a number, a bool or "
                            "a string")
            continue
        texts.append(f"{key}={_toml_value(value)}")
    return tuple(texts)


def _warn(message: str) -> None:
    warnings.warn(message, UserWarning, stacklevel=3)


def simulate(*, controller: str | None = None, states: str | None = None,
             plant_modes: int | None = None, sensor: str | None = None,
             master: str = DEFAULT_SCENARIO.master, step: float | None = None,
             stop: float | None = None, theta_d: float | None = None,
             params: Params | None = None, config: str | os.PathLike | None = None,
             system: Mapping[str, Any] | SystemSpec | None = None,
             design: str | None = None, fmi: int = 2,
             out: str | os.PathLike | None = None, rerun: str = "off",
             max_output: float = MAX_OUTPUT, parquet: bool = False) -> SimulationResult:
    """Run the closed loop once, as ``flexlink cosim run`` does.

    Parameters
    ----------
    controller : {"fsmc", "csmc"}, optional
        The controller FMU (default ``fsmc``).
    states : {"observer", "true"}, optional
        Where the controller's states come from (default ``observer``).
    plant_modes : {2, 1}, optional
        Elastic modes of the plant (default 2).
    sensor : {"ideal", "encoder"}, optional
        What the observer measures (default ``ideal``); ``encoder`` places an
        encoder instance ``sensor`` and switches the observer to the Kalman kind.
    master : {"gauss-seidel", "jacobi"}
        The master schedule; ``jacobi`` binds its validated parameter set.
    step, stop : float, optional
        Communication step and stop time [s] (defaults 0.001 and 5).
    theta_d : float, optional
        Hub-angle set-point [rad] of every controller.
    params : mapping or sequence of str, optional
        Parameters of instances: ``{"plant.payload_mass": 0.5}`` or
        ``["plant.payload_mass=0.5"]`` (``--param``).
    config : path, optional
        A system described in TOML (``--config``), instead of a preset.
    system : mapping or SystemSpec, optional
        A system as data (the layout of a ``--config`` file), instead of a preset.
    design : str, optional
        ``"robust"`` or ``"paper"``: the controllers' and observer's constants
        (``--design``). ``robust`` holds over the uncertainty envelope, ``paper`` is
        Chalhoub et al.'s. Default: the system's ``design``, else ``robust`` at 1 ms on
        either master and ``paper`` at other steps
        (:func:`flexlink.designs.default_design_for`).
    fmi : {2, 3}
        The FMI standard of flexlink's FMUs (``--fmi``): FMI 2.0 or FMI 3.0
        co-simulation, built from the same tables and cores (the same results).
    out : path, optional
        Write the run folder there (``config.toml``, ``results.csv``,
        ``summary.json``, ``run.rrd`` with ``rerun="save"``), as a unit, like
        ``--out``. Without it nothing is written (the signals are kept in memory; a
        ``rerun`` other than ``"off"`` uses a temporary folder, removed after).
    rerun : str
        ``"off"`` (default), ``"save"`` (needs ``out``), ``"spawn"``, ``"connect"``
        or ``"connect=URL"`` (``--rerun``).
    max_output : float
        Refuse a run whose results would exceed this many bytes (with ``out``).
    parquet : bool
        Also write ``results.parquet`` into ``out`` (``--parquet``; needs ``out``).

    Returns
    -------
    SimulationResult
        Also when an FMU failed or a signal stopped the run: see ``.status`` and
        ``.summary["error"]`` (the signals go up to the last good point).

    Raises
    ------
    ConfigError
        (a ``ValueError``) Every problem of the arguments, of the system and of its
        parameters, each naming the argument, its value and what is allowed.
    UnusableEnvironmentError
        If the FMUs cannot be built on this machine (no C compiler, an unusable
        FMU cache: set ``FLEXLINK_CACHE``).
    ResultsWriteError
        If the run folder ``out`` cannot be written (it keeps the previous run).

    Examples
    --------
    >>> import flexlink
    >>> result = flexlink.simulate(stop=0.5)
    >>> result.summary["settling"]
    'too short to tell'
    >>> len(result.to_pandas())
    501
    """
    from flexlink.orchestrator.job import run_in_folder, summarise_job
    from flexlink.orchestrator.rerun_process import parse_rerun_mode
    from flexlink.orchestrator.scenario import simulation_for

    options = _scenario(controller=controller, states=states, plant_modes=plant_modes,
                        sensor=sensor, master=master, step=step, stop=stop, theta_d=theta_d,
                        params=params, config=config, system=system, design=design,
                        fmi=fmi)
    problems = []
    try:
        mode, url = parse_rerun_mode(rerun) if isinstance(rerun, str) else ("?", None)
        if mode == "?":
            raise ValueError(f"rerun={shown(rerun)}: allowed: 'off', 'save', 'spawn', "
                             "'connect', 'connect=URL'")
    except ValueError as exc:
        problems.append(str(exc).replace("--rerun ", "rerun=", 1))
        mode, url = "off", None
    if mode == "save" and out is None:
        problems.append("rerun='save' writes run.rrd into the run folder: give out=FOLDER "
                        "(or rerun='spawn')")
    if not isinstance(parquet, bool):
        problems.append(f"parquet={shown(parquet)}: must be True or False")
    elif parquet and out is None:
        problems.append("parquet=True writes results.parquet into the run folder: give "
                        "out=FOLDER")
    if isinstance(max_output, bool) or not isinstance(max_output, (int, float)) \
            or not (math.isfinite(max_output) and max_output > 0):
        problems.append(f"max_output={shown(max_output)}: must be a positive number of bytes")
    problems += options.problems()
    if problems:
        raise ConfigError(problems)
    sim = simulation_for(options, warn=_warn)
    if out is None and mode == "off":
        outcome = summarise_job(sim, record=True)
        result = outcome.result
        return SimulationResult(outcome.summary, sim.spec, None, result.time,
                                list(result.columns), result.values)
    if out is None:
        with tempfile.TemporaryDirectory(prefix="flexlink-simulate-") as tmp:
            return _from_folder(run_in_folder(sim, Path(tmp) / "run", mode, url,
                                              max_output=max_output), sim.spec, keep=False)
    return _from_folder(run_in_folder(sim, Path(out), mode, url, max_output=max_output,
                                      parquet=parquet), sim.spec, keep=True)


def _from_folder(outcome: JobOutcome, spec: SystemSpec, keep: bool) -> SimulationResult:
    """The result of a run written into its folder: the signals read back from
    ``results.csv`` (every value written with 17 significant digits: the same floats)."""
    from flexlink.paper.run_data import RunDataError, load_run

    try:
        run = load_run(outcome.out_dir)
        time, columns = run.time, list(run.signals)
        values = np.column_stack([run.signals[c] for c in columns])
    except RunDataError:  # no communication point was reached (see the summary)
        time, columns = np.empty(0), list(outcome.result.columns)
        values = np.empty((0, len(columns)))
    return SimulationResult(outcome.summary, spec, Path(outcome.out_dir) if keep else None,
                            time, columns, values)


def export(out: str | os.PathLike, *, master: str = "jacobi",
           controller: str = DEFAULT_SCENARIO.controller, states: str = DEFAULT_SCENARIO.states,
           plant_modes: int = DEFAULT_SCENARIO.plant_modes,
           sensor: str = DEFAULT_SCENARIO.sensor, step: float = DEFAULT_SCENARIO.step,
           stop: float = DEFAULT_SCENARIO.stop, force: bool = False,
           fmi: int = 2) -> dict[str, Path]:
    """Write the FMUs, an SSP package of the closed loop and reference runs into ``out``,
    as ``flexlink export OUT`` does.

    Parameters
    ----------
    out : path
        The destination folder (created).
    master : {"jacobi", "gauss-seidel"}
        The master schedule the SSP is for; its parameter set validated at ``step``
        is bound in the SSP.
    controller, states, plant_modes, sensor
        The closed loop of the SSP (as :func:`simulate`).
    step, stop : float
        The SSP's experiment [s].
    force : bool
        Write even without a parameter set validated for ``master`` at ``step``
        (with an :class:`~flexlink.export.UnvalidatedExportWarning`), or into a
        folder holding files the export did not write.
    fmi : {2, 3}
        The FMI standard of the FMUs (``--fmi``). FMI 3.0: the FMUs and their
        reference runs, no SSP package (the README says why).

    Returns
    -------
    dict of str to Path
        What was written, by name (each FMU, ``ssp``, the reference runs, ...).

    Raises
    ------
    ConfigError
        (a ``ValueError``) An argument that is not allowed.
    ExportRefusedError
        (a ``ValueError``) No validated parameter set for ``master`` at ``step``, or
        ``out`` holds files the export did not write (without ``force``); nothing
        was written.
    """
    from flexlink.export.bundle import export_preset

    options = _scenario(controller=controller, states=states, plant_modes=plant_modes,
                        sensor=sensor, master=master, step=step, stop=stop, theta_d=None,
                        params=None, config=None, system=None)
    return export_preset(Path(out), master=options.master, controller=controller,
                         states=states, plant_modes=plant_modes, sensor=sensor,
                         step=options.step, stop=options.stop, force=force,
                         names={"step": "step", "stop": "stop"}, fmi=fmi)


@contextmanager
def _main_script_not_rerun() -> Iterator[None]:
    """While the sweep's worker processes start and run: the caller's script is not
    run again in each of them.

    multiprocessing's spawn (how Dask starts local workers) runs the main script of a
    ``python script.py`` again in every new process, so a script without an ``if
    __name__ == "__main__"`` guard (a notebook saved as a script) would run its
    cells again, and start a cluster of its own, in every worker. The workers run
    only flexlink's functions: they need nothing from the script, and spawn leaves
    out a main module without ``__file__`` (as a notebook's is).
    """
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if path is None or getattr(main, "__spec__", None) is not None:
        yield  # a notebook, python -c, python -m: spawn does not run a script
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path


def sweep(grid: Mapping[str, Any], *, samples: int | None = None, seed: int = 0,
          workers: int | None = None, scheduler: str | None = None,
          out: str | os.PathLike | None = None, keep_runs: bool = False,
          controller: str | None = None, states: str | None = None,
          plant_modes: int | None = None, sensor: str | None = None,
          master: str = DEFAULT_SCENARIO.master, step: float | None = None,
          stop: float | None = None, theta_d: float | None = None,
          params: Params | None = None, config: str | os.PathLike | None = None,
          system: Mapping[str, Any] | SystemSpec | None = None,
          design: str | None = None, fmi: int = 2) -> pandas.DataFrame:
    """Run a set of co-simulations on Dask, one row per point, as ``flexlink sweep``.

    Parameters
    ----------
    grid : mapping
        The axes: a name (``INSTANCE.PARAMETER``, or ``step``, ``stop``, ``master``,
        ``controller``, ``states``, ``plant_modes``, ``sensor``) to a list of values
        or a range ``"start:stop:count"``; their product is the grid, e.g.
        ``{"controller": ["csmc", "fsmc"], "plant.payload_mass": "0.1:0.5:5"}``.
    samples : int, optional
        Draw this many random points inside the axes' ranges instead of the grid.
    seed : int
        Seed of ``samples``.
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores).
    scheduler : str, optional
        Submit to an existing Dask cluster (``tcp://host:8786``).
    out : path, optional
        Write ``sweep.csv`` and ``sweep.json`` there (as a unit); without it nothing
        is written.
    keep_runs : bool
        Keep each point's run folder in ``out/runs/`` (needs ``out``).
    controller, states, plant_modes, sensor, master, step, stop, theta_d
        The scenario every point starts from (as :func:`simulate`).
    params, config, system, design, fmi
        The scenario every point starts from (as :func:`simulate`).

    Returns
    -------
    pandas.DataFrame
        One row per point, indexed by ``point``: the axes' values, the summary's
        metrics (the columns of ``sweep.csv``: ``settling_time``, ``overshoot``,
        ``max_abs_tip_deflection``, ..., ``status``, ``error``, ``wall_time``,
        ``worker``) and, with ``keep_runs``, ``run_dir``.

    Raises
    ------
    ConfigError
        (a ``ValueError``) Every problem of the axes, the options and every point's
        system, before anything runs.
    """
    import pandas as pd

    from flexlink.orchestrator.sweep import SweepSpec, plan_sweep, run_sweep
    from flexlink.orchestrator.sweep.output import METRIC_COLUMNS
    from flexlink.orchestrator.sweep.spec import axis_from_value

    base = _scenario(controller=controller, states=states, plant_modes=plant_modes,
                     sensor=sensor, master=master, step=step, stop=stop, theta_d=theta_d,
                     params=params, config=config, system=system, design=design, fmi=fmi)
    problems: list[str] = []
    axes = []
    if not isinstance(grid, Mapping):
        raise ConfigError(f"grid={shown(grid)}: must be a mapping of axis name to values, "
                          "e.g. {'controller': ['csmc', 'fsmc']}")
    for name, values in grid.items():
        if isinstance(values, (tuple, range, np.ndarray)):
            values = list(values)
        if isinstance(values, list):
            values = [v.item() if isinstance(v, np.generic) else v for v in values]
        try:
            axes.append(axis_from_value(str(name), values))
        except ConfigError as exc:
            problems += [p.replace("sweep.grid.", "grid.", 1) for p in exc.problems]
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        problems.append(f"workers={shown(workers)}: must be a whole number >= 1")
    if keep_runs and out is None:
        problems.append("keep_runs=True keeps the run folders in out/runs/: give out=FOLDER")
    spec = SweepSpec(base, tuple(axes), samples, seed)
    problems += spec.problems(require_axes=not problems) + base.problems()
    if problems:
        raise ConfigError(problems)
    plan = plan_sweep(spec)
    for warning in plan.warnings:
        _warn(warning)
    with _main_script_not_rerun():
        result = run_sweep(plan, out=Path(out) if out is not None else None, workers=workers,
                           scheduler=scheduler, keep_runs=keep_runs, progress=sys.stderr)
    columns = ["point", *spec.names, *METRIC_COLUMNS, "status", "error", "wall_time",
               "worker"]
    frame = pd.DataFrame([row.as_dict() for row in result.rows], columns=columns)
    if keep_runs:
        frame["run_dir"] = [row.run_dir for row in result.rows]
    return frame.set_index("point")
