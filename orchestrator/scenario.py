"""A run's choices as a user gives them, turned into a checked, runnable system.

``flexlink cosim run`` and ``flexlink sweep`` take the same scenario options
(``--controller``, ``--states``, ``--plant-modes``, ``--step``, ``--stop``,
``--theta-d``, ``--master``, ``--param``, ``--config``); a sweep point is such a
set of options with some of them replaced. :class:`ScenarioOptions` holds them;
:meth:`ScenarioOptions.problems` checks them on their own, :func:`build_system`
makes the system (a preset or the ``--config`` file, the set-point, the
``--param`` overrides, the parameter set validated for the master and step),
and :func:`prepare_simulation` builds the FMUs and checks the system against
their model descriptions. Each collects every problem before raising.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .system import (
    CONTROLLERS,
    DEFAULT_SCENARIO,
    SystemSpec,
    apply_parameter,
    drop_time_stamps,
    load_system,
    parse_parameter_override,
    parse_system,
    preset,
)
from .timegrid import experiment_problems

__all__ = [
    "ScenarioOptions",
    "UnusableEnvironmentError",
    "build_system",
    "prepare_simulation",
    "simulation_for",
    "parameter_validators",
    "fmu_paths",
]


class UnusableEnvironmentError(RuntimeError):
    """The machine cannot run FMUs (no C compiler, an unusable FMU cache): not the
    user's options (the command line exits 1, not 2)."""


@dataclass(frozen=True)
class ScenarioOptions:
    """The scenario options of ``flexlink cosim run``, as given (``None``: not given).

    Attributes
    ----------
    controller, states : str or None
        Preset choices (``--controller``, ``--states``).
    plant_modes : int or None
        ``--plant-modes``.
    sensor : str or None
        ``--sensor`` (``ideal`` or ``encoder``).
    step, stop : float or None
        ``--step``, ``--stop`` (they override a ``--config`` file's experiment).
    theta_d : float or None
        ``--theta-d``: every controller's set-point.
    master : str
        ``--master``.
    params : tuple of str
        ``--param INSTANCE.NAME=VALUE`` as written.
    config : Path or None
        ``--config FILE``.
    system : mapping or None
        A system already read from a file (the layout of ``--config``), used
        instead of reading ``config`` again (``config`` then only names it).
    extra : tuple of (str, str, object)
        ``(instance, parameter, value)`` set after ``params``: a sweep point's values
        of its ``--grid`` axes (messages name them so).
    spelling : {"cli", "python"}
        How messages name the options: ``--step 0.01`` (the command line) or
        ``step=0.01`` (the keyword arguments of :func:`flexlink.simulate`).
    design : str or None
        ``--design``: the named design (:data:`flexlink.designs.DESIGNS`); ``None``:
        the ``--config`` file's ``design``, else :data:`flexlink.designs.DEFAULT_DESIGN`.
    fmi : int
        ``--fmi``: the FMI standard of flexlink's FMUs (2 or 3). FMUs a system names
        by file are run in their own standard, whatever this is.
    """

    controller: str | None = None
    states: str | None = None
    plant_modes: int | None = None
    sensor: str | None = None
    step: float | None = None
    stop: float | None = None
    theta_d: float | None = None
    master: str = DEFAULT_SCENARIO.master
    params: tuple[str, ...] = ()
    config: Path | None = None
    system: Mapping[str, Any] | None = field(default=None, compare=False, repr=False)
    extra: tuple[tuple[str, str, Any], ...] = ()
    spelling: str = field(default="cli", compare=False)

    def option(self, name: str, value: Any = None) -> str:
        """How a message names option ``name`` (given ``value``): ``--theta-d 0.5`` on the
        command line, ``theta_d=0.5`` from Python."""
        if self.spelling == "python":
            return name if value is None else f"{name}={value!r}"
        flag = "--" + name.replace("_", "-")
        return flag if value is None else f"{flag} {value}"
    design: str | None = None
    fmi: int = 2

    def with_values(self, **changes) -> ScenarioOptions:
        """A copy with some options replaced."""
        return replace(self, **changes)

    @property
    def from_file(self) -> bool:
        return self.config is not None or self.system is not None

    # ------------------------------------------------------------- checks
    def experiment_problems(self) -> list[str]:
        """``--step`` and ``--stop`` as given (the defaults stand in for the other)."""
        if self.step is None and self.stop is None:
            return []
        return experiment_problems(
            self.step if self.step is not None else DEFAULT_SCENARIO.step,
            self.stop if self.stop is not None else DEFAULT_SCENARIO.stop,
            step_name=self.option("step") if self.step is not None else "step",
            stop_name=self.option("stop") if self.stop is not None else "stop")

    def design_problems(self) -> list[str]:
        from ..designs import DESIGNS

        if self.design is not None and self.design not in DESIGNS:
            return [f"{self.option('design', repr(self.design))}: allowed: "
                    f"{', '.join(DESIGNS)}"]
        return []

    def set_point_problems(self) -> list[str]:
        theta_d = self.theta_d
        if theta_d is None:
            return []  # (and the controllers' module, which imports scipy, stays unloaded)
        from ..fmus.controllers.sliding import THETA_D_MAX  # the controllers' own bound

        if not (math.isfinite(theta_d) and theta_d != 0.0 and abs(theta_d) <= THETA_D_MAX):
            return [f"{self.option('theta_d', theta_d)}: must be non-zero (the FSMC "
                    f"normalises the error by theta_d) and within +-{THETA_D_MAX:.6g} rad "
                    "(ten turns)"]
        return []

    def structure_problems(self) -> list[str]:
        """A ``--config`` combined with preset choices, malformed ``--param``."""
        problems = []
        if self.from_file and (self.controller or self.states or self.plant_modes
                               or self.sensor):
            choices = ", ".join(self.option(n) for n in ("controller", "states",
                                                         "plant_modes"))
            problems.append(f"{self.option('config')} describes the whole system: do not "
                            f"combine it with {choices} or {self.option('sensor')}")
        for text in self.params:
            try:
                parse_parameter_override(text)
            except ConfigError as exc:
                problems.extend(exc.problems)
        return problems

    def problems(self) -> list[str]:
        """Every problem the options have on their own (before any system is made)."""
        return self.experiment_problems() + self.set_point_problems() + \
            self.design_problems() + self.structure_problems() + self.fmi_problems()

    def fmi_problems(self) -> list[str]:
        """The FMI standard, if it is not one flexlink builds its FMUs for."""
        if isinstance(self.fmi, int) and not isinstance(self.fmi, bool) and self.fmi in (2, 3):
            return []
        return [f"{self.option('fmi', self.fmi)}: allowed are 2 (FMI 2.0) and 3 (FMI 3.0)"]

    def overrides(self) -> list[tuple[str, str, Any]]:
        """``--param`` parsed, then :attr:`extra` (call after :meth:`problems` is empty)."""
        return [*(parse_parameter_override(text) for text in self.params), *self.extra]


def build_system(options: ScenarioOptions,
                 warn: Callable[[str], None] | None = None) -> tuple[SystemSpec, list[str]]:
    """The system the options describe, with every parameter bound.

    In order: the preset (or the ``--config`` system with ``--step``/``--stop``
    over its experiment), ``--theta-d`` on every controller, the ``--param``
    overrides and :attr:`~ScenarioOptions.extra`, then the parameter set
    validated for the master at the step (explicit values win) and the
    observer's ``communication_step``, then the named design's parameters
    (:mod:`flexlink.designs`; explicit values and the set win). A plant outside the
    design's envelope is warned about.

    Parameters
    ----------
    options : ScenarioOptions
        Checked with :meth:`ScenarioOptions.problems` already.
    warn : callable, optional
        Gets one sentence per warning (no validated parameter set).

    Returns
    -------
    spec : SystemSpec
    problems : list of str
        What is wrong with the parameters given (unknown instance, no controller
        for ``--theta-d``, a parameter set for a role the system lacks), to be
        reported with the checks of :func:`prepare_simulation`.

    Raises
    ------
    ConfigError
        If the system itself cannot be made (an unreadable or invalid file, a bad
        preset choice, a bad experiment).
    """
    from .job import roles_of
    from .parameter_sets import bind_set, validated_set, validated_steps_text

    if options.from_file:
        spec = (parse_system(dict(options.system)) if options.system is not None
                else load_system(options.config))
        for name in ("step", "stop"):
            value = getattr(options, name)
            if value is not None:
                setattr(spec, name, value)
        found = experiment_problems(spec.step, spec.stop)
        if found:
            raise ConfigError(found)
    else:
        spec = preset(options.controller or DEFAULT_SCENARIO.controller,
                      options.states or DEFAULT_SCENARIO.states,
                      int(options.plant_modes or DEFAULT_SCENARIO.plant_modes),
                      options.step if options.step is not None else DEFAULT_SCENARIO.step,
                      options.stop if options.stop is not None else DEFAULT_SCENARIO.stop,
                      options.sensor or DEFAULT_SCENARIO.sensor)
        if options.master == "gauss-seidel":
            # flexlink's Gauss-Seidel master hands every input on time: the stamps would
            # show no lag, and leaving them open gives the same run bit for bit at the
            # cost per step of a loop without them
            drop_time_stamps(spec)
    found: list[str] = []
    if options.theta_d is not None:
        controllers = [n for n, i in spec.instances.items() if i.fmu in CONTROLLERS]
        if not controllers:
            found.append(f"{options.option('theta_d')}: the system has no controller instance")
        for name in controllers:
            apply_parameter(spec, name, "theta_d", options.theta_d)
    given_as = "params" if options.spelling == "python" else "--param"
    for inst, name, value in options.overrides()[:len(options.params)]:
        try:
            apply_parameter(spec, inst, name, value, given_as)
        except ConfigError as exc:
            found.extend(exc.problems)
    for inst, name, value in options.extra:
        if inst in spec.instances:
            apply_parameter(spec, inst, name, value)
        else:
            found.append(f"--grid {inst}.{name}: unknown instance {inst!r}; known: "
                         f"{', '.join(sorted(spec.instances))}")
    master = options.master
    from ..designs import (
        apply_design,
        default_design_for,
        design_named,
        outside_envelope,
        parse_envelope,
    )

    spec.design = options.design or spec.design or default_design_for(master, spec.step)
    design = design_named(spec.design)
    # before the parameter set: the design's values for this master win over the set's
    apply_design(spec, design, master)
    if not design.validated_for(master, spec.step) and warn is not None:
        warn(f"the {design.name} design is validated on {design.validity()} only, not on "
             f"the {master} master at {spec.step:g} s")
    parameter_set = validated_set(master, spec.step)
    if parameter_set is None and master != DEFAULT_SCENARIO.master and warn is not None:
        warn(f"no parameter set is validated for the {master} master at step "
             f"{spec.step:g} s (validated steps: {validated_steps_text(master)}); running "
             "the FMUs' defaults")
    try:
        bind_set(spec, roles_of(spec), parameter_set, _binding_causes(options, spec))
    except ConfigError as exc:
        found.extend(exc.problems)
    if design.envelope is not None and warn is not None:
        for sentence in outside_envelope(spec, design.envelope):
            warn(f"{sentence}: the {design.name} design is not made for it")
        if spec.uncertainty is not None:
            wanted = parse_envelope(spec.uncertainty)[0]
            for name, (low, high) in wanted.factors.items():
                made_low, made_high = design.envelope.factors[name]
                if low < made_low or high > made_high:
                    warn(f"uncertainty.{name} = [{low:g}, {high:g}] is wider than the "
                         f"{design.name} design's envelope [{made_low:g}, {made_high:g}]")
    return spec, found


def _binding_causes(options: ScenarioOptions, spec: SystemSpec) -> dict[str, str]:
    """What set each kind of implicit binding, as the user gave it (for
    :func:`~flexlink.orchestrator.parameter_sets.bind_set`)."""
    if options.step is not None:
        step = options.option("step", options.step)
    else:
        step = (f"experiment.step = {spec.step!r}" if options.from_file
                else f"the default step {spec.step!r} s")
    from .job import roles_of

    if options.sensor is not None:
        sensor = options.option("sensor", options.sensor)
    else:
        name = roles_of(spec).get("sensor")
        sensor = f"the {spec.instances[name].fmu} instance {name!r}" if name else "the sensor"
    return {"step": step, "sensor": sensor, "set": options.option("master", options.master)}


def simulation_for(options: ScenarioOptions, warn: Callable[[str], None] | None = None,
                   paths: dict[str, Path] | None = None):
    """The checked, runnable simulation the options describe: what ``flexlink cosim
    run``, :func:`flexlink.simulate` (and each sweep point) run.

    :meth:`ScenarioOptions.problems`, then :func:`build_system`, then
    :func:`prepare_simulation`; every problem of each stage at once.

    Parameters
    ----------
    options : ScenarioOptions
    warn : callable, optional
        Gets one sentence per warning (see :func:`build_system`), once every check
        has passed (a refused system gets its problems only).
    paths : dict, optional
        A cache of built FMU paths (see :func:`prepare_simulation`).

    Returns
    -------
    CoSimulation

    Raises
    ------
    ConfigError
        Every problem of the options, of the system and of its parameters.
    UnusableEnvironmentError
        If the FMUs cannot be built or opened.
    """
    problems = options.problems()
    if problems:
        raise ConfigError(problems)
    # Warnings wait for the checks: a run refused for a parameter (payload_mass = -1)
    # is not also warned about as a plant outside the design's envelope.
    held: list[str] = []
    spec, found = build_system(options, warn=held.append)
    sim = prepare_simulation(spec, options.master, found, paths, fmi=options.fmi)
    if warn is not None:
        for message in held:
            warn(message)
    return sim


def parameter_validators(keys) -> dict:
    """The flexlink FMUs' own parameter checks (beyond the model description)."""
    from ..fmus.build import FMU_SPECS

    return {key: FMU_SPECS[key].slave_class().check_parameters
            for key in keys if key in FMU_SPECS}


def fmu_paths(keys: Sequence[str], cache: dict[str, Path] | None = None,
              fmi: int = 2) -> dict[str, Path]:
    """The flexlink FMUs ``keys`` for FMI ``fmi``, built from the current sources (or found
    in the cache; ``cache`` holds the FMI 3.0 ones under ``<key>-fmi3``).

    Raises
    ------
    UnusableEnvironmentError
        No C compiler, a failed build, an unusable FMU cache.
    """
    from ..fmus.build import cached_fmu

    cache = {} if cache is None else cache
    entry = {key: key if fmi == 2 else f"{key}-fmi{fmi}" for key in keys}
    try:
        for key in keys:
            if entry[key] not in cache:
                cache[entry[key]] = cached_fmu(key) if fmi == 2 else cached_fmu(key, fmi=fmi)
    except RuntimeError as exc:  # no C compiler, a failed build
        raise UnusableEnvironmentError(str(exc)) from None
    except OSError as exc:
        raise UnusableEnvironmentError(
            f"the FMU cache ({exc.filename or ''}) cannot be used: {exc.strerror or exc}; "
            "set FLEXLINK_CACHE to a writable folder") from None
    return {key: cache[entry[key]] for key in keys}


def prepare_simulation(spec: SystemSpec, master: str, found: Sequence[str] = (),
                       paths: dict[str, Path] | None = None, fmi: int = 2):
    """The FMUs built (or found in the cache) and the system checked against them.

    Parameters
    ----------
    spec : SystemSpec
    master : str
        The schedule's name.
    found : sequence of str
        Problems already found (from :func:`build_system`), reported together
        with the system's.
    paths : dict, optional
        A cache of built FMU paths by key, filled as FMUs are built (a sweep
        prepares many systems).
    fmi : int
        The FMI standard of flexlink's FMUs (2 or 3).

    Returns
    -------
    CoSimulation

    Raises
    ------
    ConfigError
        Every problem: ``found`` and the checks of
        :func:`~flexlink.orchestrator.validation.check_system`.
    UnusableEnvironmentError
        If the FMUs cannot be built or opened.
    """
    from ..fmus.build import FMU_SPECS
    from .master import CoSimulation
    from .schedules import schedule_named

    keys = sorted({i.fmu for i in spec.instances.values() if i.fmu in FMU_SPECS})
    built = fmu_paths(keys, paths, fmi)
    sim = None
    problems = list(found)
    try:
        sim = CoSimulation(spec, built, schedule_named(master),
                           validators=parameter_validators(keys))
    except ConfigError as exc:
        problems += exc.problems
    except OSError as exc:
        raise UnusableEnvironmentError(f"the FMU cache cannot be used: {exc}; set FLEXLINK_CACHE "
                                 "to a writable folder") from None
    if problems:
        raise ConfigError(problems)
    return sim
