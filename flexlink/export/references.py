"""Reference runs in the FMI cross-check layout: what each FMU does with given inputs.

The files follow the FMI cross-check repository
(``fmi-cross-check/fmus/2.0/cs/<platform>/<tool>/<version>/<Model>/``), written
and read with fmpy's own helpers (:func:`fmpy.util.write_csv`,
:func:`fmpy.util.read_csv`, :func:`fmpy.util.read_ref_opt_file`):

``<Model>_in.csv``
    ``time`` and every input of the FMU, one row per communication point.
``<Model>_ref.csv``
    ``time`` and every output, produced by stepping the FMU with those inputs.
``<Model>_ref.opt``
    ``StartTime``, ``StopTime``, ``StepSize`` and ``RelTol``, one ``Name, value`` per line.

A reference covers the FMU's ``DefaultExperiment`` (start, stop and step of its
model description) unless told otherwise.

The convention of the FMI cross-check hosts (the FMU Compliance Checker,
Reference-FMUs' ``fmusim``, ``fmpy.simulate_fmu``), which is the reference's
(:func:`rerun_reference`)::

    initialize with u(t_0);                 row 0 = y after initialization
    for each t_k:  set u(t_k);  doStep(t_k, StepSize);  row k+1 = y(t_k+1)

so an output with direct feedthrough (the controllers' ``tau``, the observer's
estimates from ``theta``) in row ``k+1`` is the one after the step with
``u(t_k)`` held, not the one of ``u(t_k+1)``. This is flexlink's Jacobi schedule
with the inputs as a :class:`~flexlink.orchestrator.sources.SignalTable`, and
``fmpy.simulate_fmu(fmu, input=<_in.csv>, output_interval=StepSize)`` reproduces
``_ref.csv`` within ``RelTol`` (tests/test_export.py).

Input interpolation. The cross-check rules let a tool interpolate ``_in.csv``
linearly (or hold it for discrete inputs). Our FMUs declare
``canInterpolateInputs="false"``: an input set at ``t_k`` is held over the step
``t_k -> t_k+1`` (zero-order hold). The rows of ``_in.csv`` are exactly the
communication points, so linear interpolation and hold give the same value at
every point where the FMU sees an input, and the reference is the same for both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "REFERENCE_REL_TOL",
    "ReferenceRun",
    "default_experiment",
    "reference_inputs",
    "rerun_reference",
    "write_reference_run",
    "read_reference_run",
]

#: Relative tolerance of the reference runs (``RelTol`` of ``_ref.opt``).
REFERENCE_REL_TOL = 1e-6

#: The closed loop whose recorded signals drive each controller and the observer.
_LOOP_OF = {"csmc": "csmc", "fsmc": "fsmc", "observer": "fsmc", "kalman_observer": "fsmc",
            "encoder": "fsmc"}
#: Where each input of a controller or observer comes from in that loop.
_INPUT_SOURCES = {
    "csmc": {"theta": "plant.theta", "q1": "plant.q1", "theta_dot": "plant.theta_dot",
             "q1_dot": "plant.q1_dot"},
    "fsmc": {"theta": "plant.theta", "q1": "plant.q1", "theta_dot": "plant.theta_dot",
             "q1_dot": "plant.q1_dot"},
    "observer": {"theta": "plant.theta", "tau": "controller.tau"},
    "kalman_observer": {"theta": "plant.theta", "tau": "controller.tau"},
    "encoder": {"theta": "plant.theta"},
}
#: The time-stamp inputs a reference run leaves without a stamp (-1): in the cross-check
#: convention the inputs of t_k are held over the step whose outputs are recorded at
#: t_k+1, and the FMU takes them as of its own time, as a host that has no stamps does.
_UNSTAMPED = {"csmc": ("state_time", "torque_lead"), "fsmc": ("state_time", "torque_lead"),
              "observer": ("theta_time", "tau_time", "torque_lead"),
              "kalman_observer": ("theta_time", "tau_time", "torque_lead"),
              "encoder": ("theta_time",)}
#: Their values: no stamp (-1), no lead (0).
_UNSTAMPED_VALUE = {"torque_lead": 0.0}


@dataclass
class ReferenceRun:
    """One FMU's reference run, as :func:`read_reference_run` loads it.

    Attributes
    ----------
    model_identifier : str
        The FMU's model identifier (the file name prefix).
    inputs : numpy.ndarray
        Structured array: ``time`` then one field per input (``_in.csv``).
    reference : numpy.ndarray
        Structured array: ``time`` then one field per output (``_ref.csv``).
    start_time, stop_time, step_size, rel_tol : float
        From ``_ref.opt``.
    """

    model_identifier: str
    inputs: np.ndarray
    reference: np.ndarray
    start_time: float
    stop_time: float
    step_size: float
    rel_tol: float

    @property
    def input_names(self) -> list[str]:
        return list(self.inputs.dtype.names[1:])

    @property
    def output_names(self) -> list[str]:
        return list(self.reference.dtype.names[1:])

    def tolerance(self, name: str) -> float:
        """Absolute tolerance for output ``name``: ``RelTol`` times its largest magnitude
        (with a floor of ``RelTol`` for signals that stay near zero)."""
        peak = float(np.max(np.abs(self.reference[name]))) if len(self.reference) else 0.0
        return self.rel_tol * max(peak, 1.0)


def _structured(names: list[str], columns: list[np.ndarray]) -> np.ndarray:
    data = np.empty(len(columns[0]), dtype=[(n, np.float64) for n in names])
    for name, col in zip(names, columns, strict=True):
        data[name] = col
    return data


def default_experiment(fmu_path: Path) -> tuple[float, float]:
    """``(step, stop)`` of the FMU's ``DefaultExperiment``.

    Raises
    ------
    ValueError
        If the model description does not give both.
    """
    from flexlink.orchestrator.archive import open_fmu

    archive = open_fmu(fmu_path)
    experiment = archive.description.defaultExperiment
    if experiment is None or not experiment.stepSize or not experiment.stopTime:
        raise ValueError(f"{archive.model_identifier}: the model description has no "
                         "DefaultExperiment with stepSize and stopTime")
    return float(experiment.stepSize), float(experiment.stopTime)


def _closed_loop(loop: str, step: float, stop: float, loop_fmus: Mapping[str, Path] | None,
                 recordings: dict | None):
    from flexlink.fmus.build import cached_fmu
    from flexlink.orchestrator.master import CoSimulation
    from flexlink.orchestrator.system import preset

    key = (loop, float(step), float(stop))
    if recordings is not None and key in recordings:
        return recordings[key]
    spec = preset(loop, "true", 2, step=step, stop=stop)
    needed = sorted({i.fmu for i in spec.instances.values()})
    paths = {k: (Path(loop_fmus[k]) if loop_fmus and k in loop_fmus else cached_fmu(k))
             for k in needed}
    result = CoSimulation(spec, paths).run()
    if not result.complete:
        raise RuntimeError(f"the {loop} closed loop recording reference inputs failed: "
                           f"{result.error}")
    if recordings is not None:
        recordings[key] = result
    return result


def reference_inputs(
    key: str,
    step: float,
    stop: float,
    loop_fmus: Mapping[str, Path] | None = None,
    recordings: dict | None = None,
) -> np.ndarray:
    """The input signals of FMU ``key``'s reference run.

    Parameters
    ----------
    key : str
        A key of :data:`flexlink.fmus.build.FMU_SPECS`.
    step, stop : float
        Communication step and stop time [s].
    loop_fmus : mapping, optional
        FMU path per key for the closed loop that records the controllers' and the
        observer's inputs (default: :func:`~flexlink.fmus.build.cached_fmu`).
    recordings : dict, optional
        Closed-loop runs already made, reused and filled in (one loop serves both
        the FSMC and the observer).

    Returns
    -------
    numpy.ndarray
        Structured array with ``time`` and one field per input. The plant gets
        :func:`flexlink.profiles.paper_like_torque`; a controller gets the true
        states of the plant in the closed loop with that controller (preset
        ``states="true"``, two modes, flexlink's Gauss-Seidel master); the observer
        gets ``theta`` and ``tau`` of the FSMC loop on true states, the encoder
        that ``theta``. The time-stamp inputs are -1 (no stamp).
    """
    if key == "plant":
        from flexlink.orchestrator.timegrid import communication_points
        from flexlink.profiles import paper_like_torque

        times = communication_points(step, stop)
        return _structured(["time", "tau", "tau_time"],
                           [times, np.array([paper_like_torque(float(t)) for t in times]),
                            np.full(len(times), -1.0)])
    if key not in _INPUT_SOURCES:
        raise ValueError(f"unknown FMU {key!r}: allowed are plant, {', '.join(_INPUT_SOURCES)}")
    result = _closed_loop(_LOOP_OF[key], step, stop, loop_fmus, recordings)
    sources = _INPUT_SOURCES[key]
    unstamped = _UNSTAMPED.get(key, ())
    return _structured(["time", *sources, *unstamped],
                       [result.time, *[result.column(src) for src in sources.values()],
                        *[np.full(len(result.time), _UNSTAMPED_VALUE.get(name, -1.0))
                          for name in unstamped]])


def rerun_reference(
    fmu_path: Path,
    inputs: np.ndarray,
    step: float,
    start_values: Mapping[str, Any] | None = None,
    outputs: list[str] | None = None,
    schedule=None,
) -> np.ndarray:
    """Step an FMU with sampled inputs the way the FMI cross-check hosts do.

    The inputs of row 0 are set in initialization mode and the outputs after it
    are row 0; then, at every row ``t_k`` but the last, the inputs of ``t_k`` are
    set, ``doStep(t_k, step)`` is called and the outputs after it are row ``k+1``
    (flexlink's Jacobi schedule with a signal table as the source).

    Parameters
    ----------
    fmu_path : Path
        The ``.fmu``.
    inputs : numpy.ndarray
        Structured array: ``time`` then one field per input, rows ``k * step``.
    step : float
        Communication step [s].
    start_values : mapping, optional
        Parameter values by name.
    outputs : list of str, optional
        Real outputs to record (default: every Real output).
    schedule : Schedule, optional
        Default the hosts' convention (:class:`~flexlink.orchestrator.schedules.Jacobi`);
        :class:`~flexlink.orchestrator.schedules.GaussSeidel` reads the outputs at
        ``t_k`` after setting the inputs of ``t_k`` (flexlink's own master).

    Returns
    -------
    numpy.ndarray
        Structured array: ``time`` then the outputs.

    Raises
    ------
    flexlink.orchestrator.errors.FmuCallError
        On a failed FMI call (with the instance, the time and the FMU's message).
    """
    from flexlink.orchestrator.archive import open_fmu
    from flexlink.orchestrator.master import CoSimulation
    from flexlink.orchestrator.schedules import Jacobi
    from flexlink.orchestrator.sources import SignalTable
    from flexlink.orchestrator.system import Connection, InstanceSpec, SystemSpec

    archive = open_fmu(fmu_path)
    name = archive.model_identifier
    times = np.asarray(inputs["time"], dtype=float)
    table = SignalTable.from_structured("inputs", inputs)
    spec = SystemSpec(
        {name: InstanceSpec(name, "fmu", dict(start_values or {}))},
        [Connection(f"inputs.{u}", f"{name}.{u}") for u in table.signals],
        float(step), float(times[-1]))
    result = CoSimulation(spec, {"fmu": archive}, schedule=schedule or Jacobi(),
                          sources=[table]).run()
    if result.error is not None:
        raise result.error
    if outputs is None:
        outputs = [c.split(".", 1)[1] for c in result.columns]
    return _structured(["time", *outputs],
                       [result.time, *[result.column(f"{name}.{o}") for o in outputs]])


def write_reference_run(
    key: str,
    fmu_path: Path,
    out_dir: Path,
    step: float | None = None,
    stop: float | None = None,
    loop_fmus: Mapping[str, Path] | None = None,
    recordings: dict | None = None,
) -> dict[str, Path]:
    """Write FMU ``key``'s reference run in the FMI cross-check layout.

    Parameters
    ----------
    key : str
        A key of :data:`flexlink.fmus.build.FMU_SPECS`.
    fmu_path : Path
        The FMU (built from the current sources).
    out_dir : Path
        Destination folder (created).
    step, stop : float, optional
        Communication step and stop time [s] (the ``_ref.opt`` values; default:
        the FMU's ``DefaultExperiment``).
    loop_fmus, recordings : optional
        See :func:`reference_inputs`.

    Returns
    -------
    dict
        ``{"in": ..., "ref": ..., "opt": ...}`` paths.
    """
    from fmpy.util import write_csv

    from flexlink.orchestrator.archive import open_fmu

    md = open_fmu(fmu_path).description
    model = md.coSimulation.modelIdentifier
    default_step, default_stop = default_experiment(fmu_path)
    step = default_step if step is None else float(step)
    stop = default_stop if stop is None else float(stop)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    inputs = reference_inputs(key, step, stop, loop_fmus, recordings)
    declared = [v.name for v in md.modelVariables if v.causality == "input"]
    if sorted(declared) != sorted(inputs.dtype.names[1:]):
        raise RuntimeError(f"{model}: reference inputs {inputs.dtype.names[1:]} do not match "
                           f"the FMU's inputs {declared}")
    inputs = inputs[["time", *declared]]
    ref = rerun_reference(fmu_path, inputs, step)
    paths = {"in": out_dir / f"{model}_in.csv", "ref": out_dir / f"{model}_ref.csv",
             "opt": out_dir / f"{model}_ref.opt"}
    write_csv(paths["in"], inputs)
    write_csv(paths["ref"], ref)
    paths["opt"].write_text(
        f"StartTime, {float(inputs['time'][0])!r}\n"
        f"StopTime,  {float(inputs['time'][-1])!r}\n"
        f"StepSize,  {step!r}\n"
        f"RelTol,    {REFERENCE_REL_TOL!r}\n"
    )
    return paths


def read_reference_run(directory: Path, model_identifier: str) -> ReferenceRun:
    """Load ``<model_identifier>_in.csv``, ``_ref.csv`` and ``_ref.opt`` from ``directory``.

    Re-run an FMU against it with::

        run = read_reference_run(d, "FlexlinkPlant")
        got = rerun_reference(fmu, run.inputs, run.step_size)
        for name in run.output_names:
            assert np.max(np.abs(got[name] - run.reference[name])) <= run.tolerance(name)

    Raises
    ------
    OSError
        If a file is missing.
    ValueError
        If ``_ref.opt`` lacks an entry or is inconsistent, or a CSV file is malformed.
    """
    from fmpy.util import read_csv, read_ref_opt_file

    directory = Path(directory)
    opt = directory / f"{model_identifier}_ref.opt"
    if not opt.is_file():
        raise FileNotFoundError(f"{opt} does not exist")
    try:
        options = read_ref_opt_file(str(opt))
        inputs = read_csv(directory / f"{model_identifier}_in.csv")
        reference = read_csv(directory / f"{model_identifier}_ref.csv")
    except OSError:
        raise
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception and ValueError
        raise ValueError(f"{model_identifier}: {exc}") from None
    return ReferenceRun(model_identifier, inputs, reference, options["StartTime"],
                        options["StopTime"], options["StepSize"], options["RelTol"])
