"""The plant FMU: the two-mode (or one-mode) flexible link driven by the hub torque.

``q1``, ``q2`` are the modal coordinates the paper calls q21, q22 (link 2, modes
1 and 2).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ...physics import LinkParameters
from ..skeleton import FmuError, ParameterProblem, TableSlave, Variable, strictly_above
from .core import OUTPUT_NAMES, VELOCITY_LIMIT, PlantCore
from .kernel import load_kernel

__all__ = ["FlexlinkPlant", "VARIABLES", "check_parameters"]

_NO_FEEDTHROUGH = ()
#: Beyond a deflection of the beam's length the assumed-modes model means
#: nothing: the same bound as the plant core's divergence check.
_Q_LIMIT = LinkParameters().length

VARIABLES = (
    Variable("tau", "input", 0.0, "Hub torque, held over the communication step", "N.m"),
    Variable("tau_time", "input", -1.0,
             "Time stamp of tau: the time the controller made it for (its tau_time); "
             "negative: none", "s"),
    Variable("theta", "output", 0.0, "Hub angle", "rad", depends_on=_NO_FEEDTHROUGH),
    Variable("q1", "output", 0.0, "First modal coordinate q1 (the paper's q21)", "m",
             depends_on=_NO_FEEDTHROUGH),
    Variable("q2", "output", 0.0, "Second modal coordinate q2 (the paper's q22; 0 with one "
             "mode)", "m", depends_on=_NO_FEEDTHROUGH),
    Variable("theta_dot", "output", 0.0, "Hub angular rate", "rad/s", depends_on=_NO_FEEDTHROUGH),
    Variable("q1_dot", "output", 0.0, "Rate of q1", "m/s", depends_on=_NO_FEEDTHROUGH),
    Variable("q2_dot", "output", 0.0, "Rate of q2 (0 with one mode)", "m/s",
             depends_on=_NO_FEEDTHROUGH),
    Variable("tip_deflection", "output", 0.0, "Tip deflection W(L,t) in the rotating frame",
             "m", depends_on=_NO_FEEDTHROUGH),
    Variable("tip_x", "output", 2.3, "Payload position X in the inertial frame", "m",
             depends_on=_NO_FEEDTHROUGH),
    Variable("tip_y", "output", 0.0, "Payload position Y in the inertial frame", "m",
             depends_on=_NO_FEEDTHROUGH),
    Variable("energy", "output", 0.0, "Mechanical energy T + U", "J", depends_on=_NO_FEEDTHROUGH),
    # The receivers' clock: each compares it with its own time to see how late the
    # outputs reach it under the master's schedule (0, 1 or 2 steps) and compensates.
    Variable("sample_time", "output", 0.0,
             "Time stamp of the outputs: the time they are for (the plant's time)", "s",
             depends_on=_NO_FEEDTHROUGH),
    # A master that steps the controller before the plant hands the plant each torque a
    # step before the time it was made for; the controller sees it here and allows for it.
    Variable("torque_lead", "output", 0.0,
             "How early the torque held over the last step was applied: its tau_time minus "
             "the step's start, in whole steps (0 without a stamp)", "s",
             depends_on=_NO_FEEDTHROUGH),
    Variable("n_modes", "parameter", 2, "Number of elastic modes (1 or 2)", type="Integer",
             min=1, max=2),
    # > 0 (the validator): the mode shapes are those of a beam with a tip mass
    Variable("payload_mass", "parameter", 3.405, "Tip payload mass m_P (> 0)", "kg", min=0.0),
    # > 0 (the validator); at most the stiffest known material (diamond, ~1.2 TPa)
    Variable("youngs_modulus", "parameter", 71.70e9, "Young's modulus of the beam E (> 0)",
             "Pa", min=0.0, max=1.2e12),
    Variable("centrifugal_stiffening", "parameter", True,
             "Include the centrifugal stiffening force (eq. 5-6)", type="Boolean"),
    # The start state within the plant core's divergence bounds (any hub angle).
    Variable("theta_start", "parameter", 0.0, "Initial hub angle", "rad"),
    Variable("q1_start", "parameter", 0.0, "Initial q1", "m", min=-_Q_LIMIT, max=_Q_LIMIT),
    Variable("q2_start", "parameter", 0.0, "Initial q2 (must be 0 with one mode)", "m",
             min=-_Q_LIMIT, max=_Q_LIMIT),
    Variable("theta_dot_start", "parameter", 0.0, "Initial hub rate", "rad/s",
             min=-VELOCITY_LIMIT, max=VELOCITY_LIMIT),
    Variable("q1_dot_start", "parameter", 0.0, "Initial rate of q1", "m/s",
             min=-VELOCITY_LIMIT, max=VELOCITY_LIMIT),
    Variable("q2_dot_start", "parameter", 0.0, "Initial rate of q2 (0 with one mode)", "m/s",
             min=-VELOCITY_LIMIT, max=VELOCITY_LIMIT),
    Variable("use_compiled_kernel", "parameter", True,
             "Step with the compiled kernel shipped in binaries/ (false: the Python reference; "
             "Python anyway where the kernel is missing)", type="Boolean"),
)

_STATE_PARAMETERS = (
    "theta_start", "q1_start", "q2_start", "theta_dot_start", "q1_dot_start", "q2_dot_start",
)


def check_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
    """The plant's validator: strict positivity, and no second mode's state with one mode."""
    problems = strictly_above(values, ("payload_mass", "youngs_modulus"), 0.0)
    if values.get("n_modes") == 1:
        problems += [ParameterProblem(name, values[name], "must be 0 with n_modes = 1")
                     for name in ("q2_start", "q2_dot_start")
                     if isinstance(values.get(name), float) and values[name] != 0.0]
    return problems


class FlexlinkPlant(TableSlave):
    """Single flexible link of Chalhoub et al. (2006) with a tip payload."""

    VARIABLES = VARIABLES
    description = (
        "Single flexible link (assumed modes, 1 or 2 clamped-free modes) with a tip payload, "
        "rotating in a horizontal plane; Chalhoub et al., J. Sound Vib. 291 (2006) 437-461"
    )
    check_parameters = staticmethod(check_parameters)

    def build_core(self) -> None:
        try:
            params = LinkParameters(
                payload_mass=float(self.payload_mass),
                youngs_modulus=float(self.youngs_modulus),
                n_modes=int(self.n_modes),
                centrifugal_stiffening=bool(self.centrifugal_stiffening),
            )
            params.validate()
            kernel = load_kernel(self.resources) if self.use_compiled_kernel else None
            self.core = PlantCore(params, [getattr(self, n) for n in _STATE_PARAMETERS], kernel)
        except ValueError as exc:
            raise FmuError(str(exc)) from None

    def refresh_outputs(self) -> None:
        self._write(self.core.outputs())

    #: ``torque_lead`` of the last step (0 before one).
    _lead = 0.0

    def step(self, current_time: float, step_size: float) -> None:
        # whole steps: two masters' sums of the same steps differ in the last digits
        stamp = self.tau_time
        self._lead = (round((stamp - current_time) / step_size) * step_size
                      if stamp >= 0.0 else 0.0)
        self.core.step(self.tau, step_size)

    @property
    def torque_lead(self) -> float:
        """How early the torque of the last step was applied (its stamp minus the step's
        start)."""
        return self._lead

    @property
    def sample_time(self) -> float:
        """The outputs' time stamp: the plant's own time."""
        return self.time

    @property
    def energy(self) -> float:
        """``T + U``, computed only when a master reads it."""
        return self.core.energy() if self.core is not None else 0.0

    def _write(self, values) -> None:
        if len(values) != len(OUTPUT_NAMES):  # (a strict zip costs more than the check)
            raise ValueError(f"the plant core gave {len(values)} outputs, not "
                             f"{len(OUTPUT_NAMES)}")
        # plain instance attributes (no property among them): set in one call
        self.__dict__.update(zip(OUTPUT_NAMES, values))  # noqa: B905 - lengths checked
