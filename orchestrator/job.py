"""One co-simulation job end to end: run, write results, summarise.

Whatever ends the run (completion, an FMU error, a non-finite output, a
signal), the results up to the last good communication point are written into
the job's folder: ``config.toml`` (the exact system, to repeat the run),
``results.csv`` (streamed as the run goes; FMI cross-check layout),
``run.rrd`` when Rerun saves to a file, and ``summary.json`` last (the metrics,
the status ``complete``, ``failed``, ``interrupted`` or ``terminated``, the wall
time and the error, the diagnostic instances that failed while the run went on
(``failed_instances``: name -> time and error), strict JSON). The CLI writes the folder as a unit
(:mod:`~flexlink.orchestrator.run_folder`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..fmus.table import table_type
from .errors import ConfigError
from .master import CoSimulation, RunResult
from .metrics import Summary
from .observers import Observer, ProgressBar
from .pool import InstancePool
from .results import ResultsWriter, write_csv
from .run_folder import RunFolder
from .sizes import MAX_OUTPUT, human_bytes, output_size, size_problem
from .stopping import StopRequest, exit_code_for
from .system import CONTROLLERS, OBSERVERS, SystemSpec

__all__ = ["JobOutcome", "ResultsWriteError", "run_job", "run_in_folder", "summarise_job",
           "job_summary", "roles_of", "set_point_of", "write_csv", "strict_json",
           "describe_system", "start_value", "size_problem", "output_size", "human_bytes",
           "MAX_OUTPUT"]


class ResultsWriteError(RuntimeError):
    """The results could not be written (a full disk, a file size limit, permissions)."""


@dataclass
class JobOutcome:
    """What :func:`run_job` produced."""

    result: RunResult
    summary: dict
    out_dir: Path | None

    @property
    def exit_code(self) -> int:
        """0 complete, 1 an FMU failed, 128 + the signal that stopped it (130 Ctrl-C)."""
        if self.result.stop_signal is not None:
            return exit_code_for(self.result.stop_signal)
        return 0 if self.result.error is None else 1


def roles_of(spec: SystemSpec) -> dict[str, str]:
    """Which instance plays the plant, the sensor, the observer and the controller."""
    roles = {}
    for name, inst in spec.instances.items():
        if inst.fmu == "plant":
            roles.setdefault("plant", name)
        elif inst.fmu == "encoder":
            roles.setdefault("sensor", name)
        elif inst.fmu in OBSERVERS:
            roles.setdefault("observer", name)
        elif inst.fmu in CONTROLLERS:
            roles.setdefault("controller", name)
    return roles


def set_point_of(spec: SystemSpec, sim: CoSimulation, roles: dict[str, str]) -> float | None:
    """The controller's ``theta_d`` (its parameter, else the FMU's start value)."""
    name = roles.get("controller")
    if name is None:
        return None
    inst = spec.instances[name]
    if "theta_d" in inst.parameters:
        return float(inst.parameters["theta_d"])
    md = sim.descriptions[inst.fmu]
    for var in md.modelVariables:
        if var.name == "theta_d":
            return float(var.start)
    return None


def start_value(spec: SystemSpec, sim: CoSimulation, instance: str, name: str):
    """Parameter ``name`` of ``instance``: as the system sets it, else its FMU's start
    value (typed as the model description declares it); ``None`` when neither."""
    inst = spec.instances[instance]
    if name in inst.parameters:
        return inst.parameters[name]
    for var in sim.descriptions[inst.fmu].modelVariables:
        if var.name == name:
            kind = {"Real": float, "Integer": int, "String": str}.get(table_type(var.type))
            if var.type == "Boolean":
                return str(var.start).lower() in ("true", "1")
            return kind(var.start) if kind and var.start is not None else var.start
    return None


def describe_system(sim: CoSimulation) -> dict:
    """What ran, in the terms of ``cosim run``'s options: ``controller`` (its FMU),
    ``states`` (``observer`` or ``true``: what the controller reads), ``plant_modes``,
    ``sensor`` (``ideal``, or the FMU between the plant and the observer),
    ``observer_kind``; ``None`` for a role the system lacks. The master and the step
    are the summary's own ``master`` and ``step``."""
    spec = sim.spec
    roles = roles_of(spec)
    controller, observer, plant = (roles.get(r) for r in ("controller", "observer", "plant"))
    states = None
    if controller is not None:
        sources = {c.source_instance for c in spec.connections
                   if c.target_instance == controller}
        states = ("observer" if observer in sources else "true" if plant in sources
                  else None)
    sensor = roles.get("sensor")
    return {
        "controller": spec.instances[controller].fmu if controller else None,
        "states": states,
        "plant_modes": start_value(spec, sim, plant, "n_modes") if plant else None,
        "sensor": spec.instances[sensor].fmu if sensor else "ideal",
        "observer_kind": start_value(spec, sim, observer, "kind") if observer else None,
    }


def strict_json(summary: dict) -> dict:
    """``summary`` with every non-finite number replaced by ``None``; the replaced
    fields are listed under ``non_finite`` with their value, so the file stays strict
    JSON (no ``NaN``/``Infinity``) and says why a metric is missing."""
    replaced: dict[str, str] = {}

    def clean(value, path):
        if isinstance(value, float) and not math.isfinite(value):
            replaced[path] = repr(value)
            return None
        if isinstance(value, dict):
            return {k: clean(v, f"{path}.{k}" if path else k) for k, v in value.items()}
        return value

    out = clean(summary, "")
    if replaced:
        out["non_finite"] = replaced
    return out


def run_job(
    sim: CoSimulation,
    out_dir: Path,
    rerun_mode: str = "save",
    rerun_url: str | None = None,
    progress_stream=None,
    stop: StopRequest | None = None,
    pool: InstancePool | None = None,
    parquet: bool = False,
) -> JobOutcome:
    """Run ``sim`` and write its results into ``out_dir`` (which must exist).

    ``pool`` (see :mod:`~flexlink.orchestrator.pool`) lends the FMU instances;
    ``parquet`` adds ``results.parquet`` (:func:`~flexlink.orchestrator.parquet.write_parquet`).

    Raises
    ------
    ResultsWriteError
        If a file cannot be written; the folder is then incomplete.
    """
    wall_start = time.perf_counter()
    spec = sim.spec
    roles = roles_of(spec)
    theta_d = set_point_of(spec, sim, roles)
    out_dir = Path(out_dir)
    summary_observer = Summary(roles, theta_d)
    writer = ResultsWriter(out_dir / "results.csv")
    observers: list[Observer] = [writer, summary_observer,
                                 ProgressBar(progress_stream or sys.stderr)]
    sink = None
    try:
        (out_dir / "config.toml").write_text(spec.to_toml())
        if rerun_mode != "off":
            from .rerun_sink import RerunSink

            plant = roles.get("plant")
            modes = int(spec.instances[plant].parameters.get("n_modes", 2)) if plant else 2
            sink = RerunSink(rerun_mode, out_dir, roles, theta_d, modes, rerun_url, stop=stop)
            observers.append(sink)
        result = sim.run(observers, record=False, stop=stop, pool=pool)
        writer.close()
    except OSError as exc:
        raise ResultsWriteError(f"could not write the results into {out_dir}: {exc}") from None
    finally:
        writer.close(quiet=True)
        if sink is not None:
            sink.close()
    if parquet:
        from .parquet import write_parquet

        try:
            write_parquet(out_dir / "results.csv", out_dir / "results.parquet")
        except OSError as exc:
            raise ResultsWriteError(f"could not write the results into {out_dir}: "
                                    f"{exc}") from None
    summary = job_summary(sim, summary_observer, result, theta_d, wall_start, stop)
    try:
        (out_dir / "summary.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n")
    except OSError as exc:
        raise ResultsWriteError(f"could not write the results into {out_dir}: {exc}") from None
    return JobOutcome(result, summary, out_dir)


def run_in_folder(sim: CoSimulation, out_dir: Path, rerun_mode: str = "off",
                  rerun_url: str | None = None, *, stop: StopRequest | None = None,
                  max_output: float = MAX_OUTPUT, progress_stream=None,
                  parquet: bool = False) -> JobOutcome:
    """Run ``sim`` into the run folder ``out_dir``, written as a unit
    (:class:`~flexlink.orchestrator.run_folder.RunFolder`): what ``flexlink cosim run``
    does once its options are checked.

    Parameters
    ----------
    sim : CoSimulation
    out_dir : Path
        The run folder (``--out``): it holds the previous run until this one ends.
    rerun_mode, rerun_url
        Where the signals stream (see :func:`run_job`).
    stop : StopRequest, optional
        Checked at every communication point.
    max_output : float
        Refuse a run whose results would exceed this many bytes.
    progress_stream : text stream, optional
        Where the progress bar is drawn (on a terminal only; default stderr).
    parquet : bool
        Also write ``results.parquet`` (the same table, by pyarrow).

    Returns
    -------
    JobOutcome
        With ``out_dir`` the run folder.

    Raises
    ------
    ConfigError
        The results would exceed ``max_output`` or the disk's free space, ``out_dir``
        cannot be written or another run holds it; nothing was run.
    ResultsWriteError, OSError
        The results could not be written; ``out_dir`` holds the previous run.
    """
    out_dir = Path(out_dir)
    size = size_problem(output_size(len(sim.grid), len(sim.columns), rerun_mode == "save",
                                    parquet),
                        max_output, out_dir,
                        f"{len(sim.grid):,} communication points x {len(sim.columns)} signals")
    if size:
        raise ConfigError(size)
    folder = RunFolder(out_dir)
    try:
        staging = folder.acquire()
    except OSError as exc:
        raise ConfigError(f"--out {str(out_dir)!r}: cannot be written "
                          f"({exc.strerror or exc})") from None
    try:
        outcome = run_job(sim, staging, rerun_mode, rerun_url, progress_stream, stop,
                          parquet=parquet)
        folder.commit()
    except (ResultsWriteError, OSError):
        folder.abandon()
        raise
    finally:
        folder.release()
    outcome.out_dir = out_dir
    return outcome


def summarise_job(sim: CoSimulation, stop: StopRequest | None = None,
                  pool: InstancePool | None = None, record: bool = False) -> JobOutcome:
    """Run ``sim`` for its summary only: what :func:`run_job` puts in
    ``summary.json``, without writing anything (``out_dir`` is ``None``); with
    ``record`` the signals are kept in memory (``outcome.result.values``)."""
    wall_start = time.perf_counter()
    roles = roles_of(sim.spec)
    theta_d = set_point_of(sim.spec, sim, roles)
    summary_observer = Summary(roles, theta_d)
    result = sim.run([summary_observer], record=record, stop=stop, pool=pool)
    summary = job_summary(sim, summary_observer, result, theta_d, wall_start, stop)
    return JobOutcome(result, summary, None)


def job_summary(sim: CoSimulation, summary_observer: Summary, result: RunResult,
                theta_d: float | None, wall_start: float,
                stop: StopRequest | None = None) -> dict:
    """The contents of ``summary.json``: the metrics, how the run ended, its timing and
    experiment, as strict JSON (see :func:`strict_json`)."""
    spec = sim.spec
    summary = summary_observer.metrics
    summary["wall_time"] = time.perf_counter() - wall_start
    summary["startup_time"] = result.startup_time
    summary["loop_time"] = result.loop_time
    summary["status"] = result.status
    summary["error"] = str(result.error) if result.error is not None else None
    summary["failed_instances"] = {
        name: {"time": exc.time, "error": str(exc)}
        for name, exc in result.failed_instances.items()}
    summary["signal"] = None if result.stop_signal is None else stop.name if stop else None
    summary["master"] = result.schedule
    summary["design"] = sim.spec.design
    summary["theta_d"] = theta_d
    summary["step"] = spec.step
    summary["stop"] = spec.stop
    summary.update(describe_system(sim))
    summary["implicit_parameters"] = [b.as_dict() for b in spec.bindings]
    return strict_json(summary)
