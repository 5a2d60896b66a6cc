"""Named designs of the controllers and the observer, and the uncertainty envelope.

Two designs, chosen by name (``--design`` on ``cosim run`` and ``sweep``, ``design =``
in a system TOML):

``robust`` (the default at the 1 ms step it is made for, on flexlink's Gauss-Seidel
    master and on the Jacobi schedule; elsewhere the default is ``paper``)
    holds over the envelope :data:`DEFAULT_ENVELOPE` (Young's modulus 0.8-1.2x,
    payload 0.25-2x of the nominal link). It keeps the paper's laws (CSMC, FSMC with
    its eta-FIS, the Luenberger current estimator) and changes their constants:

    - the equivalent control's elastic coupling is scaled down
      (``coupling_scale``): the paper's full cancellation of ``ghat_r1`` turns into
      positive feedback on ``q1`` as soon as the real link is softer than the model
      (linear loop: spectral radius 1.06-1.11 per sample at E 0.8x); the modal rate
      ``q1_dot`` damps the mode (``modal_damping``) and the hub rate gets extra
      damping (``hub_damping``);
    - the hub follows a minimum-jerk approach to ``theta_d`` (``approach_time``)
      instead of a step, with the rigid-body feedforward that the scaled-down
      cancellation no longer supplies (``rigid_feedforward``, sized for the heavier
      payloads of the envelope): the paper's step
      arrives at full speed and its braking excites the link;
    - ``F3`` (eq. 11's bound on ``|g_r1 - ghat_r1|``) is the mismatch over the
      envelope along that approach, so that the law stays in its boundary layer,
      where it is the linear loop analysed;
    - the observer's poles are slower (the estimate then follows the true link's
      hub motion, not the nominal model's).

    Each master has its own gains (:meth:`Design.parameters_for`): on the Jacobi
    schedule the validated parameter set's predictions (the controllers'
    ``predict_steps``, the observer's ``prediction_estimator``) bridge the step of
    delay, and the Gauss-Seidel gains then destabilise the plant's second elastic
    mode (1665 rad/s, 95 degrees of phase per step); the Jacobi gains cancel none of
    the coupling, damp the mode harder and keep the observer's start-up stage.

    The constants were found by maximising the worst-case decay rate of the linear
    sampled loop (:func:`worst_case_decay`, two-mode plant, 1 ms, on each master)
    over the envelope's 5 x 4 grid, true states and observer, then checked with the
    nonlinear sweep ``studies/robustness.toml`` on each master.

``paper``
    the constants of Chalhoub et al. (2006) as flexlink reproduces the paper
    (the FMUs' own defaults): ``flexlink paper`` runs with them.

This module is the one place of the designs' constants and of the envelope.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .fmus.observer.luenberger import STARTUP_TIME
from .physics import LinkParameters

__all__ = ["Envelope", "Design", "DEFAULT_ENVELOPE", "DESIGNS", "DEFAULT_DESIGN",
           "FALLBACK_DESIGN", "default_design_for",
           "ENVELOPE_PARAMETERS", "parse_envelope", "design_named", "apply_design",
           "outside_envelope", "worst_case_decay"]

#: The plant parameters an envelope may bound: name -> nominal value.
ENVELOPE_PARAMETERS: dict[str, float] = {
    "youngs_modulus": LinkParameters().youngs_modulus,
    "payload_mass": LinkParameters().payload_mass,
}


@dataclass(frozen=True)
class Envelope:
    """Bounds on plant parameters, as factors of the nominal values.

    Attributes
    ----------
    factors : mapping of str to (float, float)
        ``{plant parameter: (lowest factor, highest factor)}`` of the nominal value
        (:data:`ENVELOPE_PARAMETERS`).
    """

    factors: Mapping[str, tuple[float, float]]

    def bounds(self, name: str) -> tuple[float, float]:
        """The absolute bounds of ``name`` (SI units)."""
        low, high = self.factors[name]
        return low * ENVELOPE_PARAMETERS[name], high * ENVELOPE_PARAMETERS[name]

    def corners(self) -> list[dict[str, float]]:
        """Every corner, as absolute plant parameter values."""
        points: list[dict[str, float]] = [{}]
        for name in self.factors:
            points = [{**p, name: v} for p in points for v in self.bounds(name)]
        return points

    def to_dict(self) -> dict[str, list[float]]:
        return {name: list(pair) for name, pair in self.factors.items()}


#: The default envelope: Young's modulus 0.8-1.2x 71.70 GPa, payload 0.25-2x 3.405 kg.
DEFAULT_ENVELOPE = Envelope({"youngs_modulus": (0.8, 1.2), "payload_mass": (0.25, 2.0)})


def parse_envelope(table: Any, where: str = "uncertainty") -> tuple[Envelope, list[str]]:
    """The envelope of an ``[uncertainty]`` table, and every problem in it.

    The table maps a plant parameter (:data:`ENVELOPE_PARAMETERS`) to
    ``[low, high]`` factors of its nominal value, ``0 < low <= 1 <= high``; the
    parameters it leaves out keep the default envelope's bounds.
    """
    problems: list[str] = []
    factors = dict(DEFAULT_ENVELOPE.factors)
    if not isinstance(table, dict):
        return DEFAULT_ENVELOPE, [f"{where} = {table!r}: must be a table of plant parameter = "
                                  "[low, high] factors of the nominal value"]
    for name, value in table.items():
        if name not in ENVELOPE_PARAMETERS:
            problems.append(f"{where}.{name}: unknown; allowed: "
                            f"{', '.join(ENVELOPE_PARAMETERS)}")
            continue
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                      and math.isfinite(v) for v in value))
        if not ok or not 0.0 < value[0] <= 1.0 <= value[1]:
            problems.append(f"{where}.{name} = {value!r}: must be [low, high] factors of the "
                            "nominal value with 0 < low <= 1 <= high")
            continue
        factors[name] = (float(value[0]), float(value[1]))
    return Envelope(factors), problems


@dataclass(frozen=True)
class Design:
    """A named set of controller and observer parameters.

    Attributes
    ----------
    name : str
    summary : str
        One line for ``--help`` and reports.
    parameters : mapping
        ``{FMU key: {parameter: value}}``; keys ``csmc``, ``fsmc``, ``observer``.
    envelope : Envelope
        What the design is made for.
    masters : tuple of str
        The master schedules it is validated on (``None``: any).
    steps : tuple of float
        The communication steps [s] it is validated at (``None``: any).
    per_master : mapping
        ``{master: {FMU key: {parameter: value}}}``: on that master these replace
        ``parameters`` key by key (:meth:`parameters_for`).
    """

    name: str
    summary: str
    parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    envelope: Envelope | None = None
    masters: tuple[str, ...] | None = None
    steps: tuple[float, ...] | None = None
    per_master: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(default_factory=dict)

    def parameters_for(self, master: str) -> dict[str, dict[str, Any]]:
        """``{FMU key: {parameter: value}}`` of the design on ``master``."""
        merged = {key: dict(values) for key, values in self.parameters.items()}
        for key, values in self.per_master.get(master, {}).items():
            merged.setdefault(key, {}).update(values)
        return merged

    def validated_for(self, master: str, step: float) -> bool:
        """Whether the design is validated on ``master`` at ``step``."""
        return ((self.masters is None or master in self.masters)
                and (self.steps is None or any(math.isclose(step, s, rel_tol=1e-9)
                                               for s in self.steps)))

    def validity(self) -> str:
        """Where the design is validated, for messages."""
        return (f"the {', '.join(self.masters or ('any',))} master at "
                f"{', '.join(f'{s:g} s' for s in self.steps) if self.steps else 'any step'}")


#: The robust design's law constants, shared by the CSMC and the FSMC (inside the
#: boundary layer both are the same linear law: kbar = lambda Phi).
_ROBUST_LAW = {
    "lambda": 47.25,
    "coupling_scale": 0.518,
    "modal_damping": 385.0,
    "hub_damping": 586.7,
    # 1 - coupling_scale (0.482) would supply the nominal link's rigid inertia; 0.8 leaves
    # the heavy corners margin (0.8x E, 2x payload, observer: 0.078 mm at rest, not 0.12)
    "rigid_feedforward": 0.8,
    "approach_time": 3.15,
    "F3": 60.0,
}

#: The robust design's law on the Jacobi schedule (with the controllers' one-step
#: prediction of its parameter set): the second elastic mode, which the prediction on
#: the one-mode model does not see, takes the Gauss-Seidel gains' radius to 1.11; these
#: keep 3.8/s of decay over the envelope (:func:`worst_case_decay`, master jacobi).
_ROBUST_JACOBI_LAW = {
    **_ROBUST_LAW,
    "lambda": 78.6,
    "coupling_scale": 0.0,
    "modal_damping": 1232.0,
    "hub_damping": 1494.0,
    # with no coupling cancelled the nominal link's rigid inertia is a factor of 1; 1.6
    # leaves the heavy corners margin (0.8x E, 2x payload, observer: 0.048 mm at rest,
    # 0.14 mm with 1)
    "rigid_feedforward": 1.6,
}

DESIGNS: dict[str, Design] = {
    "robust": Design(
        "robust",
        "holds over Young's modulus 0.8-1.2x and payload 0.25-2x (the default)",
        {"csmc": dict(_ROBUST_LAW), "fsmc": dict(_ROBUST_LAW),
         "observer": {"flex_pole_re": -78.0, "flex_pole_im": 386.7, "rigid_pole_1": -52.8,
                      "rigid_pole_2": -60.4}},
        # step-then-pass runs the Gauss-Seidel loop (the time stamps), so its gains
        DEFAULT_ENVELOPE, ("gauss-seidel", "jacobi", "step-then-pass"), (1e-3,),
        per_master={"jacobi": {
            "csmc": dict(_ROBUST_JACOBI_LAW), "fsmc": dict(_ROBUST_JACOBI_LAW),
            "observer": {"flex_pole_re": -196.5, "flex_pole_im": 679.0,
                         "rigid_pole_1": -63.7, "rigid_pole_2": -63.8,
                         # the Jacobi set runs without the start-up stage (its poles are
                         # the paper design's); without it these poles meet the switch-on
                         # with the prior's error: 1100 N m peaks, not 43
                         "startup_time": STARTUP_TIME}}}),
    "paper": Design("paper", "the constants of Chalhoub et al. (2006), exact at the nominal "
                             "link only"),
}
#: The design a run gets unless it names one (on a master it is validated on).
DEFAULT_DESIGN = "robust"
#: The design a run gets where the default design is not validated: the robust
#: design's margin is made for the 1 ms step (linear loop over the envelope,
#: Gauss-Seidel, observer: 2.9/s at 1 ms, 1.2/s at 1.5 ms, unstable at 0.5, 2 and 5 ms).
FALLBACK_DESIGN = "paper"


def default_design_for(master: str, step: float) -> str:
    """The design a run on ``master`` at ``step`` gets when it names none."""
    return (DEFAULT_DESIGN if DESIGNS[DEFAULT_DESIGN].validated_for(master, step)
            else FALLBACK_DESIGN)


def design_named(name: str) -> Design:
    """The design called ``name``.

    Raises
    ------
    ValueError
        Naming the value and the allowed names.
    """
    try:
        return DESIGNS[name]
    except (KeyError, TypeError):
        raise ValueError(f"design = {name!r}: allowed: {', '.join(DESIGNS)}") from None


def apply_design(spec, design: Design, master: str = "gauss-seidel") -> None:
    """Give every controller and observer instance of ``spec`` the design's parameters
    on ``master``, except those the system sets already (a user's explicit value wins).

    Run before the master's parameter set is bound: the design's values then win over
    the set's, which fills in the rest (the Jacobi set's predictions)."""
    parameters = design.parameters_for(master)
    for instance in spec.instances.values():
        for name, value in parameters.get(instance.fmu, {}).items():
            instance.parameters.setdefault(name, value)


def outside_envelope(spec, envelope: Envelope) -> list[str]:
    """One sentence per plant parameter of ``spec`` outside ``envelope``."""
    found = []
    for name, inst in spec.instances.items():
        if inst.fmu != "plant":
            continue
        for parameter in envelope.factors:
            value = inst.parameters.get(parameter, ENVELOPE_PARAMETERS[parameter])
            low, high = envelope.bounds(parameter)
            if isinstance(value, (int, float)) and not low <= value <= high:
                found.append(f"{name}.{parameter} = {value:g} is outside the design envelope "
                             f"[{low:g}, {high:g}] ({envelope.factors[parameter][0]:g}-"
                             f"{envelope.factors[parameter][1]:g}x the nominal "
                             f"{ENVELOPE_PARAMETERS[parameter]:g})")
    return found


def worst_case_decay(design: Design, envelope: Envelope = DEFAULT_ENVELOPE,
                     states: str = "observer", step: float = 1e-3, plant_modes: int = 2,
                     points: int = 5, master: str = "gauss-seidel"
                     ) -> tuple[float, list[tuple[dict[str, float], float]]]:
    """The slowest decay rate [1/s] of the linear sampled loop over the envelope.

    The loop of :func:`flexlink.analysis.analyse` (on ``master``, inside the boundary
    layer) with the design's law and observer poles on that master over the
    parameter set validated for ``master`` at ``step``, as a run binds them (on the
    loop without time stamps: with the switches of the form the stamps give, which the
    analysis models), on the plant at each point of a ``points`` x ``points``
    grid spanning the envelope (corners included). Negative: some point is unstable.

    Returns
    -------
    worst, per_point
        The minimum of ``-ln(spectral radius) / step``, and each point's value.
    """
    import numpy as np

    from .analysis import LoopDesign, analyse
    from .orchestrator.job import roles_of
    from .orchestrator.parameter_sets import bind_set, validated_set
    from .orchestrator.system import drop_time_stamps, preset

    spec = drop_time_stamps(preset("csmc", states, plant_modes, step=step, stop=max(step, 1.0)))
    apply_design(spec, design, master)
    bind_set(spec, roles_of(spec), validated_set(master, step))
    loop = LoopDesign.from_parameters(step, plant_modes, states, {
        role: spec.instances[role].parameters for role in ("controller", "observer")})
    names = list(envelope.factors)
    axes = [np.linspace(*envelope.bounds(n), points) for n in names]
    grid = [dict(zip(names, map(float, values), strict=True))
            for values in np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(names), -1).T]
    per_point = []
    for plant in grid:
        result = analyse(loop, master, plant=plant)
        per_point.append((plant, -math.log(result.spectral_radius) / step))
    return min(rate for _, rate in per_point), per_point
