"""The runtime checks: the FMU's C API driven through fmpy, in a worker process.

:data:`RUNTIME_CHECKS` is the table, in the order the checks run. Each check
takes the worker's :class:`~flexlink.compliance.session.Session` and the
:class:`Options` and returns the one-line detail of a pass; it fails by raising
:class:`~flexlink.compliance.session.CheckFailed`, does not apply by raising
:class:`~flexlink.compliance.session.CheckSkipped`. The harness
(:mod:`~flexlink.compliance.harness`) runs them crash-isolated.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flexlink.orchestrator.errors import ConfigError, FmuCallError
from flexlink.orchestrator.fmi import STATUS_NAMES, WARNING

from .session import CheckedInstance, CheckFailed, CheckSkipped, Session, start_value
from .static import shorten

__all__ = ["Options", "RUNTIME_CHECKS", "read_reference_files"]

_ERROR = STATUS_NAMES.index("fmi2Error")
_DISCARD = STATUS_NAMES.index("fmi2Discard")


@dataclass(frozen=True)
class Options:
    """What the checks are given besides the FMU.

    Attributes
    ----------
    cycles : int
        Instantiate/free cycles of the ``repeated`` check.
    ref_dir : Path or None
        Where the ``reference-run`` check looks for the FMU's reference run.
    """

    cycles: int = 40
    ref_dir: Path | None = None


def read_reference_files(ref_dir: Path, model_identifier: str):
    """The reference run of ``model_identifier`` in ``ref_dir`` (or ``ref_dir/<Model>``).

    Returns :class:`flexlink.export.ReferenceRun` (the exporter's loader, the one
    definition of the layout), or None when there is no ``<Model>_ref.csv``.
    """
    from flexlink.export import read_reference_run

    ref_dir = Path(ref_dir)
    for folder in (ref_dir, ref_dir / model_identifier):
        if (folder / f"{model_identifier}_ref.csv").is_file():
            return read_reference_run(folder, model_identifier)
    return None


def _max_diff(a: list[list[float]], b: list[list[float]]) -> float:
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        return math.inf
    if x.size == 0:
        return 0.0
    scale = 1.0 + np.abs(y)
    return float(np.max(np.abs(x - y) / scale))


_SAME = 1e-12  # "the same result": relative difference of a deterministic FMU


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


# ----------------------------------------------------------- the checks
def _check_lifecycle(s: Session, options: Options) -> str:
    inst = s.new("lifecycle")
    inst.initialize()
    got = inst.get_all("after initialization")
    if s.tunable:
        inst.set_vars(s.tunable)
    rows = inst.run(amplitude=0.01)
    inst.get_all("after the last step")
    inst.free()
    del rows
    hs = sorted(set(s.steps))
    return (f"{len(s.steps)} steps (h {hs[0]:.3g} to {hs[-1]:.3g} s), {got} variables got "
            f"{3 if s.vars else 0}x, {len(s.parameters)} parameter(s) and {len(s.inputs)} "
            f"input(s) set, {len(s.real_outputs)} Real output(s) finite")


def _check_reset(s: Session, options: Options) -> str:
    inst = s.new("reset")
    inst.initialize()
    first = inst.run(amplitude=0.01)
    reset = inst.named("Reset")
    inst.must(reset, inst.slave.reset)
    inst.initialize()
    rows = inst.run(amplitude=0.01)
    inst.free()
    diff = _max_diff(rows, first)
    if not diff <= _SAME:
        raise CheckFailed(f"the run after {reset} differs from the first (max rel. diff "
                       f"{diff:.3g})")
    return f"after {reset} the run repeats the first exactly (max rel. diff {diff:.1g})"


def _check_instances(s: Session, options: Options) -> str:
    amplitudes = (0.0, 0.01, -0.02)
    solo = []
    for a in amplitudes:
        inst = s.new("solo")
        inst.initialize()
        solo.append(inst.run(a))
        inst.free()
    side = [s.new("side") for _ in amplitudes]
    for inst in side:
        inst.initialize()
    rows = [[inst.outputs("after initialization")] for inst in side]
    for h in s.steps:  # interleaved: every instance steps before the next point
        for inst, a, out in zip(side, amplitudes, rows, strict=True):
            if s.real_inputs:
                inst.set_vars(s.real_inputs, inst.input_values(inst.time, a))
            inst.step(h)
            out.append(inst.outputs(f"after {inst.named('DoStep')} to t = {inst.time:.6g}"))
    for inst in side:
        inst.free()
    diffs = [_max_diff(r, ref) for r, ref in zip(rows, solo, strict=True)]
    worst = max(diffs)
    if not worst <= _SAME:
        k = diffs.index(worst)
        raise CheckFailed(f"instance {k + 1} of {len(side)} side by side differs from its run "
                       f"alone (max rel. diff {worst:.3g}): instances share state")
    distinct = _max_diff(solo[1], solo[2]) > 0.0
    return (f"{len(side)} instances stepped side by side match their runs alone "
            f"(max rel. diff {worst:.1g})" + ("" if distinct or not s.real_inputs else
                                              "; note: the inputs did not change the outputs"))


def _check_repeated(s: Session, options: Options) -> str:
    cycles = options.cycles

    def cycle():
        inst = s.new("cycle")
        inst.initialize()
        for h in s.steps[:3]:
            inst.step(h)
        inst.free()

    for _ in range(5):  # warm-up: first imports, caches, allocator pools
        cycle()
    before = _rss_mb()
    for _ in range(cycles):
        cycle()
    growth = _rss_mb() - before
    limit = max(5.0, 0.1 * cycles)
    text = (f"{cycles} instantiate/init/step/free cycles: RSS grew {growth:.2f} MB "
            f"(limit {limit:g} MB)")
    if growth > limit:
        raise CheckFailed(text)
    return text


def _check_state(s: Session, options: Options) -> str:
    if not s.cs.canGetAndSetFMUstate:
        raise CheckSkipped("canGetAndSetFMUstate=\"false\": not claimed")
    inst = s.new("state")
    inst.initialize()
    # Save well into the run (past the switch-on of a controller, say), then 20 steps.
    steps = s.step_sizes(60)
    inst.run(0.01, steps[:40])
    saved_time = inst.time
    state = []
    get, set_ = inst.named("GetFMUstate"), inst.named("SetFMUstate")
    inst.must(get, lambda: state.append(inst.get_state()))
    at_save = inst.outputs(f"at {get}")
    first = inst.run(0.01, steps[40:])
    results = []
    for attempt in (1, 2):  # a state can be restored more than once
        inst.must(set_, lambda: inst.set_state(state[0]))
        inst.time = saved_time
        restored = inst.outputs(f"after {set_}")
        if _max_diff([restored], [at_save]) > _SAME:
            raise CheckFailed(f"outputs after {set_} (restore {attempt}) differ from "
                           f"those at {get}")
        results.append(inst.run(0.01, steps[40:]))
    inst.must(inst.named("FreeFMUstate"), lambda: inst.free_state(state[0]))
    inst.free()
    diff = max(_max_diff(r, first) for r in results)
    if not diff <= _SAME:
        raise CheckFailed(f"save, step, restore, step again differs (max rel. diff {diff:.3g})")
    moved = _max_diff([first[-1]], [at_save]) > 0.0
    return (f"save at t = {saved_time:.4g} s, 20 steps, restore (twice), 20 steps again: "
            f"identical (max rel. diff {diff:.1g})" + ("" if moved else
                                                       "; note: the outputs did not move"))


def _first(vs, pred=lambda v: True):
    return next((v for v in vs if pred(v)), None)


def _expect_error(inst: CheckedInstance, status: int, what: str) -> str:
    error = inst.status_name(_ERROR)
    if status == _ERROR:
        return f"{what}: {error}{inst.said()}"
    if status == _DISCARD:
        raise CheckFailed(f"{what} returned {inst.status_name(_DISCARD)}, not {error}")
    raise CheckFailed(f"{what} was accepted ({inst.status_name(status)})")


def _check_set_output(s: Session, options: Options) -> str:
    v = _first(s.outputs, lambda v: v.type in ("Real", "Float64")) or _first(s.outputs)
    if v is None:
        raise CheckSkipped("the FMU has no output")
    inst = s.new("forbidden")
    inst.initialize()
    value = 0.0 if v.type in ("Real", "Float64") else start_value(v)
    status = inst.try_set(v, value)
    detail = _expect_error(inst, status, f"{s.prefix}Set{v.type}(output {v.name})")
    inst.free()
    return detail


def _check_set_fixed(s: Session, options: Options) -> str:
    v = _first(s.parameters, lambda v: v.variability == "fixed")
    if v is None:
        raise CheckSkipped("the FMU has no fixed parameter with a start value")
    inst = s.new("forbidden")
    inst.initialize()
    status = inst.try_set(v, start_value(v))
    detail = _expect_error(inst, status,
                           f"{s.prefix}Set{v.type}(fixed parameter {v.name}) after "
                           "initialization")
    inst.free()
    return detail


def _check_non_finite(s: Session, options: Options) -> str:
    v = _first(s.real_inputs)
    if v is None:
        raise CheckSkipped("the FMU has no Real (Float64) input")
    details = []
    for bad in (math.nan, math.inf):
        inst = s.new("forbidden")
        inst.initialize()
        status = inst.try_set(v, bad)
        where = f"{s.prefix}Set{v.type}({v.name} = {bad!r})"
        step = inst.named("DoStep")
        if status <= WARNING:
            t = inst.time
            status = inst.call(step, lambda i=inst, t=t: i.do_step(t, s.h))
            where += f" then {step}"
            if status <= WARNING:
                values = inst.get_reals([o.valueReference for o in s.real_outputs])
                bad_out = [o.name for o, x in zip(s.real_outputs, values, strict=True)
                           if not math.isfinite(x)]
                raise CheckFailed(f"{where} returned {inst.status_name(status)}"
                              + (f"; non-finite output(s) {shorten(bad_out)}" if bad_out
                                  else ""))
        if status != _ERROR:
            raise CheckFailed(f"{where} returned {inst.status_name(status)}, not "
                              f"{inst.status_name(_ERROR)}")
        details.append(f"{bad!r}")
        inst.free()
    return f"{v.name} = {' and '.join(details)}: {inst.status_name(_ERROR)}{inst.said()}"


def _check_reference(s: Session, options: Options) -> str:
    """Re-run the reference with its inputs through flexlink's master
    (:func:`flexlink.export.rerun_reference`, the protocol the references are
    written with) and compare every output within ``RelTol`` times its peak."""
    from flexlink.export import rerun_reference

    ref_dir = options.ref_dir
    if not ref_dir:
        raise CheckSkipped("no --ref-dir given")
    ident = s.cs.modelIdentifier
    try:
        run = read_reference_files(Path(ref_dir), ident)
    except (OSError, ValueError) as exc:
        raise CheckFailed(f"cannot read the reference run of {ident}: {exc}") from None
    if run is None:
        raise CheckSkipped(f"no {ident}_ref.csv in {ref_dir}")
    names = {v.name: v for v in s.vars}
    unknown = [n for n in run.output_names + run.input_names if n not in names]
    if unknown:
        raise CheckFailed(f"the reference names unknown variable(s) {shorten(unknown)}")
    if len(run.inputs) == 0 or len(run.reference) == 0:
        raise CheckFailed(f"{ident}_in.csv or {ident}_ref.csv has no rows")
    try:
        got = rerun_reference(s.fmu, run.inputs, run.step_size, outputs=run.output_names)
    except ConfigError as exc:
        raise CheckSkipped(f"cannot drive this FMU from its _in.csv: {exc}") from None
    except FmuCallError as exc:
        raise CheckFailed(str(exc)) from None
    times = np.asarray(got["time"], dtype=float)
    ref_t = np.asarray(run.reference["time"], dtype=float)
    worst, where = 0.0, ""
    for name in run.output_names:
        value = np.interp(ref_t, times, got[name])
        err = float(np.max(np.abs(value - run.reference[name]))) / run.tolerance(name)
        if not err <= worst:
            worst, where = err, name
    text = (f"{len(ref_t)} points x {len(run.output_names)} output(s), step "
            f"{run.step_size:g} s: max error {worst:.2g} x the tolerance (RelTol "
            f"{run.rel_tol:g} x peak)" + (f", at {where}" if where else ""))
    if not worst <= 1.0:
        raise CheckFailed(text)
    return text


#: The runtime checks in the order they run: name -> function of the session and the
#: options that returns the detail of a pass (or raises CheckFailed / CheckSkipped).
RUNTIME_CHECKS: dict[str, Callable[[Session, Options], str]] = {
    "lifecycle": _check_lifecycle,
    "reset": _check_reset,
    "instances": _check_instances,
    "repeated": _check_repeated,
    "state.rollback": _check_state,
    "forbidden.set-output": _check_set_output,
    "forbidden.set-fixed-parameter": _check_set_fixed,
    "forbidden.non-finite-input": _check_non_finite,
    "reference-run": _check_reference,
}

