"""Export flexlink's FMUs for other FMI tools: reference runs, an SSP package, host set-up.

Reference runs follow the layout of the FMI cross-check repository
(``fmi-cross-check/fmus/2.0/cs/<platform>/<tool>/<version>/<Model>/``):

``<Model>_in.csv``
    ``time`` and every input of the FMU, one row per communication point.
``<Model>_ref.csv``
    ``time`` and every Real output, produced by stepping the FMU with those inputs.
``<Model>_ref.opt``
    ``StartTime``, ``StopTime``, ``StepSize`` and ``RelTol``, one ``Name, value`` per line.

Input interpolation. The cross-check rules let a tool interpolate ``_in.csv``
linearly (or hold it for discrete inputs). Our FMUs declare
``canInterpolateInputs="false"``: an input set at ``t_k`` is held over the step
``t_k -> t_k+1`` (zero-order hold). The rows of ``_in.csv`` are exactly the
communication points, so linear interpolation and hold give the same value at
every point where the FMU sees an input, and the reference is the same for both.
The reference is computed as (:func:`rerun_reference`)::

    for each t_k:  set u(t_k);  read y(t_k);  doStep(t_k, StepSize)

so an output at ``t_k`` is consistent with the input at ``t_k`` (this matters for
outputs with direct feedthrough: the controllers' ``tau``, the observer's
estimates from ``theta``). ``fmpy.simulate_fmu`` samples the outputs right
after ``doStep``, *before* it applies the input of the new point, so its
feedthrough outputs are those of the previous input: compare with this loop,
not with ``simulate_fmu``, for the controllers and the observer.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "REFERENCE_STEP",
    "REFERENCE_STOP",
    "REFERENCE_REL_TOL",
    "ReferenceRun",
    "reference_inputs",
    "rerun_reference",
    "write_reference_run",
    "read_reference_run",
]

#: Communication step, stop time and relative tolerance of the reference runs.
REFERENCE_STEP = 1e-3
REFERENCE_STOP = 1.0
REFERENCE_REL_TOL = 1e-6

#: The closed loop whose recorded signals drive each controller and the observer.
_LOOP_OF = {"csmc": "csmc", "fsmc": "fsmc", "observer": "fsmc"}
#: Where each input of a controller or observer comes from in that loop.
_INPUT_SOURCES = {
    "csmc": {"theta": "plant.theta", "q1": "plant.q1", "theta_dot": "plant.theta_dot",
             "q1_dot": "plant.q1_dot"},
    "fsmc": {"theta": "plant.theta", "q1": "plant.q1", "theta_dot": "plant.theta_dot",
             "q1_dot": "plant.q1_dot"},
    "observer": {"theta": "plant.theta", "tau": "controller.tau"},
}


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


def _times(step: float, stop: float) -> np.ndarray:
    n = math.floor(stop / step + 1e-9)
    return np.arange(n + 1) * step


def reference_inputs(
    key: str,
    step: float = REFERENCE_STEP,
    stop: float = REFERENCE_STOP,
    loop_fmus: Mapping[str, Path] | None = None,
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

    Returns
    -------
    numpy.ndarray
        Structured array with ``time`` and one field per input. The plant gets
        :func:`flexlink.profiles.paper_like_torque`; a controller gets the true
        states of the plant in the closed loop with that controller (preset
        ``states="true"``, two modes); the observer gets ``theta`` and ``tau`` of the
        FSMC loop on true states.
    """
    if key == "plant":
        from .profiles import paper_like_torque

        times = _times(step, stop)
        return _structured(["time", "tau"],
                           [times, np.array([paper_like_torque(float(t)) for t in times])])
    if key not in _INPUT_SOURCES:
        raise ValueError(f"unknown FMU {key!r}: allowed are plant, {', '.join(_INPUT_SOURCES)}")
    from .fmus.build import cached_fmu
    from .orchestrator.master import CoSimulation
    from .orchestrator.system import preset

    spec = preset(_LOOP_OF[key], "true", 2, step=step, stop=stop)
    needed = sorted({i.fmu for i in spec.instances.values()})
    paths = {k: (Path(loop_fmus[k]) if loop_fmus and k in loop_fmus else cached_fmu(k))
             for k in needed}
    result = CoSimulation(spec, paths).run()
    if not result.complete:
        raise RuntimeError(f"the closed loop recording {key}'s inputs failed: {result.error}")
    sources = _INPUT_SOURCES[key]
    return _structured(["time", *sources],
                       [result.time, *[result.column(src) for src in sources.values()]])


def rerun_reference(
    fmu_path: Path,
    inputs: np.ndarray,
    step: float,
    start_values: Mapping[str, Any] | None = None,
    outputs: list[str] | None = None,
) -> np.ndarray:
    """Step an FMU with sampled inputs, zero-order hold at the communication step.

    At every row ``t_k`` of ``inputs`` the inputs are set, the outputs read, then
    ``doStep(t_k, step)`` (none after the last row).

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

    Returns
    -------
    numpy.ndarray
        Structured array: ``time`` then the outputs.

    Raises
    ------
    flexlink.orchestrator.errors.FmuCallError
        On a failed FMI call (with the instance, the time and the FMU's message).
    """
    import shutil

    from fmpy import extract, read_model_description

    from .orchestrator.fmi import FmuInstance

    md = read_model_description(str(fmu_path))
    if outputs is None:
        outputs = [v.name for v in md.modelVariables
                   if v.causality == "output" and v.type == "Real"]
    in_names = list(inputs.dtype.names[1:])
    times = np.asarray(inputs["time"], dtype=float)
    u = np.column_stack([inputs[n] for n in in_names]) if in_names else np.zeros((len(times), 0))
    y = np.full((len(times), len(outputs)), np.nan)
    unzipdir = extract(str(fmu_path))
    inst = None
    try:
        inst = FmuInstance(md.coSimulation.modelIdentifier, md, unzipdir)
        inst.setup(float(times[0]), float(times[-1]))
        inst.enter_initialization()
        inst.set_start_values(dict(start_values or {}))
        write = inst.writer(in_names) if in_names else None
        read = inst.reader(outputs)
        if write is not None:
            write(u[0])
        inst.exit_initialization()
        for k, t in enumerate(times):
            inst.time = float(t)
            if write is not None:
                write(u[k])
            read(y[k])
            if k < len(times) - 1:
                inst.step(float(t), step)
    finally:
        if inst is not None:
            inst.free()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return _structured(["time", *outputs], [times, *y.T])


def _write_structured(path: Path, data: np.ndarray) -> None:
    names = list(data.dtype.names)
    with open(path, "w") as fh:
        fh.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(fh, np.column_stack([data[n] for n in names]), delimiter=",", fmt="%.17g")


def _read_structured(path: Path) -> np.ndarray:
    with open(path) as fh:
        names = [n.strip().strip('"') for n in fh.readline().strip().split(",")]
    values = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return _structured(names, list(values.T))


def write_reference_run(
    key: str,
    fmu_path: Path,
    out_dir: Path,
    step: float = REFERENCE_STEP,
    stop: float = REFERENCE_STOP,
    loop_fmus: Mapping[str, Path] | None = None,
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
    step, stop : float
        Communication step and stop time [s] (the ``_ref.opt`` values).
    loop_fmus : mapping, optional
        See :func:`reference_inputs`.

    Returns
    -------
    dict
        ``{"in": ..., "ref": ..., "opt": ...}`` paths.
    """
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path))
    model = md.coSimulation.modelIdentifier
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    inputs = reference_inputs(key, step, stop, loop_fmus)
    declared = [v.name for v in md.modelVariables if v.causality == "input"]
    if sorted(declared) != sorted(inputs.dtype.names[1:]):
        raise RuntimeError(f"{model}: reference inputs {inputs.dtype.names[1:]} do not match "
                           f"the FMU's inputs {declared}")
    inputs = inputs[["time", *declared]]
    ref = rerun_reference(fmu_path, inputs, step)
    paths = {"in": out_dir / f"{model}_in.csv", "ref": out_dir / f"{model}_ref.csv",
             "opt": out_dir / f"{model}_ref.opt"}
    _write_structured(paths["in"], inputs)
    _write_structured(paths["ref"], ref)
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
    """
    directory = Path(directory)
    options: dict[str, float] = {}
    for line in (directory / f"{model_identifier}_ref.opt").read_text().splitlines():
        if "," in line:
            name, value = line.split(",", 1)
            options[name.strip()] = float(value)
    missing = {"StartTime", "StopTime", "StepSize", "RelTol"} - set(options)
    if missing:
        raise ValueError(f"{model_identifier}_ref.opt: missing {', '.join(sorted(missing))}")
    return ReferenceRun(
        model_identifier,
        _read_structured(directory / f"{model_identifier}_in.csv"),
        _read_structured(directory / f"{model_identifier}_ref.csv"),
        options["StartTime"], options["StopTime"], options["StepSize"], options["RelTol"],
    )
