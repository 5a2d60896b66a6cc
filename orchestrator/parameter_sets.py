"""Parameter sets validated for a master schedule and a communication step.

The paper's loop is designed for flexlink's Gauss-Seidel master, where the torque
at ``t_k`` uses the states of ``t_k``. On a Jacobi master (libcosim, fmpy's SSP
runner, most other tools) each feedthrough stage adds one step of delay, and the
loop needs other component settings. This module is the one table of which
settings are known to work for which master and step: ``flexlink cosim run
--master`` and ``flexlink export --master`` bind them, and the tests that
validate them read them from here.

Each set names parameters by role (``plant``, ``observer``, ``controller``), not
by instance, and says why it is valid. :mod:`flexlink.analysis` shows each one
stable near the set-point on both plants (``tests/test_analysis.py``).

A set holds at one step or over a range of steps (every step of it: the analysis on a
grid of the range, the study and the tests at the steps they ran). No set between 1.4
and 2 ms: from 1.5 ms the law's own boundary-layer loop on the two-mode plant is
unstable in the linear analysis, on time as well (at 1.5 ms the loops still settle with
the residual vibration of the step-limit study; at 1.75 ms they fail on Gauss-Seidel too,
so no master can hold them there).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import ConfigError
from .system import TIME_STAMP_INPUTS, Binding, SystemSpec

__all__ = ["ParameterSet", "LOOP_SET", "JACOBI_SWITCHES", "wires_time_stamps",
           "VALIDATED_SETS", "validated_set", "validated_steps",
           "validated_steps_text", "bind_set", "sensor_measurement_model",
           "SENSOR_OBSERVER_KIND", "DEFAULT_CAUSES"]

#: The observer kind of a system with a sensor whose observer's ``kind`` is not given
#: (and no parameter set binds the observer's Luenberger poles): behind an encoder the
#: Luenberger kind turns quantisation into torque chatter (27.5 N m RMS at rest behind
#: the 12-bit default encoder on the default job) where the Kalman kind, told the
#: encoder's measurement model, stays at 0.18 N m (README, "The loop at rest against the
#: sensor"). The paper design on the Jacobi master keeps the set's validated Luenberger
#: observer; the robust design brings its own poles, and there the Kalman kind keeps the
#: torque at rest at 1.9-2.3 N m at the envelope's corners (the Luenberger kind: 17-460).
SENSOR_OBSERVER_KIND = "kalman"


@dataclass(frozen=True)
class ParameterSet:
    """Component settings validated for one master schedule at one step.

    Attributes
    ----------
    master : str
        ``gauss-seidel``, ``jacobi`` or ``step-then-pass``.
    step : float
        Communication step [s]: the set's step, or the first of its range.
    parameters : dict
        ``{role: {parameter: value}}`` on top of the FMUs' defaults.
    evidence : str
        What validates it (the test that checks it).
    unstamped : dict
        ``{role: {parameter: value}}`` bound too on a system that does not wire the
        time stamps: the switches that give it, on this master, the compensation the
        stamped FMUs make themselves (the predictions of a Jacobi master).
    up_to : float, optional
        The last step of the set's range [s]: it holds for every step from ``step`` to
        this one (the analysis on a grid of the range, the study and the tests at
        :attr:`measured`). None: at ``step`` alone.
    measured : tuple of float
        The steps of the range that the runs measured (the tests run each).
    """

    master: str
    step: float
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    evidence: str = ""
    unstamped: dict[str, dict[str, Any]] = field(default_factory=dict)
    up_to: float | None = None
    measured: tuple[float, ...] = ()

    def covers(self, step: float) -> bool:
        """Whether the set holds at ``step`` (its range, or its step, to 1e-9 relative)."""
        if math.isclose(self.step, step, rel_tol=1e-9):
            return True
        top = self.up_to if self.up_to is not None else self.step
        return self.step <= step <= top or math.isclose(top, step, rel_tol=1e-9)

    @property
    def steps_measured(self) -> tuple[float, ...]:
        """:attr:`measured`, or the set's step."""
        return self.measured or (self.step,)

    def steps_text(self) -> str:
        """``0.00025-0.0014 s`` for a range, ``0.002 s`` for one step."""
        if self.up_to is None:
            return f"{self.step:g} s"
        return f"{self.step:g}-{self.up_to:g} s"

    def loop_parameters(self) -> dict[str, dict[str, Any]]:
        """``{role: {parameter: value}}`` of the loop the FMUs run with the set on its
        master: the parameters and the switches of :attr:`unstamped`, which the time
        stamps amount to (the form :mod:`flexlink.analysis` models)."""
        merged = {role: dict(values) for role, values in self.parameters.items()}
        for role, values in self.unstamped.items():
            merged.setdefault(role, {}).update(values)
        return merged


#: The loop set: one FMU set for every master schedule (the exported loop). The
#: Kalman kind of observer, whose model (the test-bed link, two modes) sees the second
#: elastic mode that a Jacobi master's step of delay destabilises through the
#: Luenberger kind's one-mode model (flexlink.analysis: radius 0.9938 against 1.095,
#: two modes, observer). With the time stamps wired (every preset and export) the FMUs
#: see the lag each master gives them and compensate it themselves.
LOOP_SET: dict[str, dict[str, Any]] = {"observer": {"kind": "kalman"}}

#: What the time stamps do on a Jacobi master, as switches for a system that does not
#: wire them: the observer's prediction form and the controllers' one-step prediction
#: (the same loop, tests/orchestrator/test_time_stamps.py).
JACOBI_SWITCHES: dict[str, dict[str, Any]] = {
    "observer": {"prediction_estimator": True},
    "controller": {"predict_steps": 1},
}

_JACOBI_EVIDENCE = (
    "the loop set: studies/master_lag.py, all 8 loops (ideal sensor and 12-bit encoder) "
    "on flexlink's three schedules, libcosim and fmpy's simulate_ssp against flexlink's "
    "Gauss-Seidel run of the same set; tests/orchestrator/test_parameter_sets.py "
    "holds each run to its bands. flexlink.analysis: stable in both phases of the law "
    "on both plants (tests/test_analysis.py).")

def _copied(parameters: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    return {role: dict(values) for role, values in parameters.items()}


#: The range of steps below 2 ms where every set holds: every loop is stable in both
#: phases of the law on a 0.01 ms grid of it (flexlink.analysis; from 1.5 ms the law's own
#: boundary-layer loop on two modes is not, on time as well), and the study holds the 8
#: loops at each step it ran there (studies/master_lag.py: 0.25, 0.3, 0.5, 0.75, 1, 1.15,
#: 1.2, 1.25, 1.3 and 1.4 ms, both sensors, flexlink's schedules and libcosim).
_RANGE = (0.25e-3, 1.4e-3)
#: The steps of the range the test suite runs (tests/orchestrator/test_parameter_sets.py):
#: 1.2 ms is where the late controllers predict on the link in the reaching phase.
_MEASURED = (0.25e-3, 0.5e-3, 1e-3, 1.2e-3)
_STUDY = ("studies/master_lag.py: all 8 loops within the bands of the Gauss-Seidel loop "
          "at 0.25, 0.3, 0.5, 0.75, 1, 1.15, 1.2, 1.25, 1.3 and 1.4 ms")

#: Every validated set. Gauss-Seidel and step-then-pass run the FMUs' defaults.
VALIDATED_SETS: tuple[ParameterSet, ...] = (
    ParameterSet("gauss-seidel", _RANGE[0], {},
                 "the paper's step: tests/test_cli.py, tests/fmus/observer/test_closed_loop.py; "
                 "tests/orchestrator/test_master.py; " + _STUDY + " (the reference runs)",
                 up_to=_RANGE[1], measured=_MEASURED),
    # Stepped in the order of the feedthrough, each FMU passing its outputs on at once, no
    # connection is late, and the time stamps show the observer its measurement one step
    # early: the loop is the Gauss-Seidel one (bit for bit on true states with the CSMC and
    # with the robust design on the default loop).
    ParameterSet("step-then-pass", _RANGE[0], {},
                 "tests/orchestrator/test_schedules.py, tests/orchestrator/test_time_stamps.py; "
                 + _STUDY, up_to=_RANGE[1], measured=_MEASURED),
    # Jacobi: the loop set (above).
    ParameterSet("jacobi", _RANGE[0], _copied(LOOP_SET), _JACOBI_EVIDENCE,
                 _copied(JACOBI_SWITCHES), up_to=_RANGE[1], measured=_MEASURED),
    # At 2 ms the controllers on the two-mode plant's true states predict them on the link
    # itself (fmus/controllers/late_states.py), where the design model's prediction diverges.
    ParameterSet("jacobi", 2e-3, _copied(LOOP_SET), _JACOBI_EVIDENCE, _copied(JACOBI_SWITCHES)),
    ParameterSet("step-then-pass", 2e-3, {}, "studies/master_lag.py: all 8 loops within the "
                                             "bands of the Gauss-Seidel loop"),
    ParameterSet("gauss-seidel", 2e-3, {}, "the step limit study (docs/results/studies.md): "
                                           "every loop settles at 2 ms"),
)


def validated_steps(master: str) -> list[float]:
    """The steps the sets for ``master`` were measured at (each set's step, or the steps of
    its range the runs measured), ascending: the steps the tests run."""
    return sorted(step for s in VALIDATED_SETS if s.master == master
                  for step in s.steps_measured)


def validated_steps_text(master: str) -> str:
    """``0.00025-0.0014 s, 0.002 s``: where a set is validated for ``master`` (or
    ``none yet``)."""
    sets = sorted((s for s in VALIDATED_SETS if s.master == master), key=lambda s: s.step)
    return ", ".join(s.steps_text() for s in sets) if sets else "none yet"


def validated_set(master: str, step: float) -> ParameterSet | None:
    """The set validated for ``master`` at ``step`` (in its range, or at its step to 1e-9
    relative), or ``None``."""
    for candidate in VALIDATED_SETS:
        if candidate.master == master and candidate.covers(step):
            return candidate
    return None


def sensor_measurement_model(spec: SystemSpec, roles: dict[str, str]) -> dict[str, float]:
    """A Kalman observer's measurement model from the encoder that feeds it.

    ``measurement_resolution`` (the encoder's count angle, ``2 pi / counts``, 0 without
    counts) and ``measurement_noise_std`` (its ``noise_std``), from the sensor's
    parameters or its FMU's defaults; empty unless the system has a sensor and an
    observer of ``kind = "kalman"`` (or a sensor value of the wrong type: the system
    check reports it).
    """
    if "sensor" not in roles or "observer" not in roles:
        return {}
    observer = spec.instances[roles["observer"]]
    if observer.fmu != "kalman_observer" and observer.parameters.get("kind") != "kalman":
        return {}
    from ..fmus.encoder.core import resolution
    from ..fmus.encoder.slave import VARIABLES as ENCODER_VARIABLES

    given = {v.name: v.start for v in ENCODER_VARIABLES if v.causality == "parameter"}
    given.update(spec.instances[roles["sensor"]].parameters)
    counts, noise = given["counts_per_revolution"], given["noise_std"]
    if (not isinstance(counts, int) or isinstance(counts, bool) or counts < 0
            or not isinstance(noise, (int, float)) or isinstance(noise, bool)):
        return {}
    return {"measurement_resolution": resolution(counts), "measurement_noise_std": float(noise)}


#: The Luenberger kind's error poles (observer FMU parameters).
_LUENBERGER_POLES = ("flex_pole_re", "flex_pole_im", "rigid_pole_1", "rigid_pole_2")


def _binds_luenberger_poles(parameter_set: ParameterSet | None,
                            given: Mapping[str, Any]) -> bool:
    """Whether ``parameter_set`` would give the observer Luenberger poles that ``given``
    (the instance's parameters so far: the user's, the design's) leaves open: the set's
    observer is then the one validated, and it is the Luenberger kind."""
    if parameter_set is None:
        return False
    observer = parameter_set.parameters.get("observer", {})
    return any(name in observer and name not in given for name in _LUENBERGER_POLES)


def wires_time_stamps(spec: SystemSpec, roles: Mapping[str, str]) -> bool:
    """Whether the FMUs see the lag themselves: the controller reads its states' time
    stamp and the observer (if any) its measurement's."""
    read = {(c.target_instance, c.target_variable) for c in spec.connections
            if c.target_variable in TIME_STAMP_INPUTS}
    return ("controller" in roles and (roles["controller"], "state_time") in read
            and ("observer" not in roles or (roles["observer"], "theta_time") in read))


#: What :func:`bind_set` names as the cause of a binding when the caller does not say
#: which option it was: the sensor, the step, the parameter set (by cause).
DEFAULT_CAUSES = {"sensor": "the sensor", "step": "the step", "set": "the parameter set"}


def bind_set(spec: SystemSpec, roles: dict[str, str], parameter_set: ParameterSet | None,
             causes: Mapping[str, str] | None = None) -> list[Binding]:
    """Set the set's parameters on the instances that play each role, the observer's
    ``communication_step`` to the experiment's step (its gain at the start) and, behind
    a sensor, the observer's kind (:data:`SENSOR_OBSERVER_KIND` unless given or the set
    binds the observer's Luenberger poles), a Kalman observer's measurement model
    from the encoder's parameters (:func:`sensor_measurement_model`). (A controller on
    the estimates keeps its lag correction behind an encoder: the Kalman observer does
    not correct a prediction within the count read, so the correction feeds no
    quantisation back.)

    Parameters already given in ``spec`` win over the set (a user's explicit choice),
    and an observer given Luenberger poles (by a design or the user) keeps the
    Luenberger kind whatever ``kind`` the set names.

    Parameters
    ----------
    spec : SystemSpec
        Changed in place; the bindings are appended to ``spec.bindings``.
    roles : dict
        :func:`~flexlink.orchestrator.job.roles_of` ``spec``.
    parameter_set : ParameterSet or None
    causes : mapping, optional
        The option behind each kind of binding, as the user gave it: ``"sensor"``
        (the observer's kind and measurement model), ``"step"`` (its
        ``communication_step``), ``"set"`` (the parameter set's values); the
        default names them generically (:data:`DEFAULT_CAUSES`).

    Returns
    -------
    list of Binding
        Every parameter set here (not those the spec gave already), in order.

    Raises
    ------
    ConfigError
        If the set names a role the system does not have.
    """
    named = {**DEFAULT_CAUSES, **(causes or {})}
    wanted: dict[tuple[str, str], tuple[Any, str]] = {}  # (role, parameter): (value, cause)
    made: list[Binding] = []
    if "observer" in roles:
        observer = spec.instances[roles["observer"]]
        if ("sensor" in roles and observer.fmu == "observer" and "kind" not in observer.parameters
                and not _binds_luenberger_poles(parameter_set, observer.parameters)):
            observer.parameters["kind"] = SENSOR_OBSERVER_KIND
            made.append(Binding(observer.name, "kind", SENSOR_OBSERVER_KIND, named["sensor"]))
        wanted["observer", "communication_step"] = (spec.step, "step")
        wanted.update({("observer", name): (value, "sensor")
                       for name, value in sensor_measurement_model(spec, roles).items()})
    if parameter_set is not None:
        chosen = (parameter_set.parameters if wires_time_stamps(spec, roles)
                  else parameter_set.loop_parameters())
        for role, values in chosen.items():
            if role not in roles:
                raise ConfigError(f"the {parameter_set.master} parameter set at step "
                                  f"{parameter_set.step!r} s sets the {role}, which this "
                                  "system does not have")
            wanted.update({(role, name): (value, "set") for name, value in values.items()})
    for (role, name), (value, cause) in wanted.items():
        instance = spec.instances[roles[role]]
        if (role, name, cause) == ("observer", "kind", "set") and (
                instance.fmu == "kalman_observer"  # the kind itself, no parameter
                or any(pole in instance.parameters for pole in _LUENBERGER_POLES)):
            continue  # poles given (a design's, the user's): they are the Luenberger kind's
        if name not in instance.parameters:
            instance.parameters[name] = value
            made.append(Binding(instance.name, name, value, named[cause]))
    made += _estimates_model(spec, roles, parameter_set, named)
    spec.bindings.extend(made)
    return made


def _estimates_model(spec: SystemSpec, roles: Mapping[str, str],
                     parameter_set: ParameterSet | None, named: Mapping[str, str]) -> list:
    """On a lagging master's set, a controller on a Kalman observer's estimates is told the
    modes of the observer's model (``state_model_modes``): the estimates follow that link,
    and where the design model's prediction of them one step late fails (1.5 ms), the
    controller predicts them on it (:mod:`flexlink.fmus.controllers.late_states`)."""
    if (parameter_set is None or parameter_set.master == "gauss-seidel"
            or "controller" not in roles or "observer" not in roles
            or not wires_time_stamps(spec, roles)):  # the prediction of stamped inputs
        return []
    observer, controller = spec.instances[roles["observer"]], spec.instances[roles["controller"]]
    kalman = observer.fmu == "kalman_observer" or observer.parameters.get("kind") == "kalman"
    reads = any(c.target_instance == controller.name and c.source_instance == observer.name
                for c in spec.connections)
    if not (kalman and reads) or "state_model_modes" in controller.parameters:
        return []
    from ..fmus.observer.kalman import model_modes_for

    modes = model_modes_for(spec.step, int(observer.parameters.get("model_modes", 0)))
    controller.parameters["state_model_modes"] = modes
    return [Binding(controller.name, "state_model_modes", modes, named["set"])]
