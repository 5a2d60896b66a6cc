"""The controller FMUs: conventional (CSMC) and fuzzy-tuned (FSMC) sliding-mode control.

Both are sampled-data controllers: the communication step is the sampling
period. The torque at a communication point ``t_k`` is a direct function of the
four state inputs at ``t_k`` (direct feedthrough, declared in the model
description), so the outputs are recomputed when they are read after an input
was set (at most one evaluation per sample, reused by ``fmi2DoStep``); the
internal states (the boundary-layer thickness Phi and the V2 weight w) advance
only in ``fmi2DoStep``, with the inputs of ``t_k`` held.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from pythonfmu.enums import Fmi2Status

from ..skeleton import FmuError, TableSlave, Variable, guarded
from .fuzzy import (
    ALPHA_INPUT_CENTRES,
    ALPHA_LARGE,
    ALPHA_ZERO,
    ETA_INPUT_CENTRES,
    ETA_LARGE,
    ETA_SMALL,
    default_alpha_fis,
    default_eta_fis,
)
from .sliding import V2_WINDOWS, SlidingModeCore, SmcParameters, V2Settings

__all__ = ["FlexlinkCsmc", "FlexlinkFsmc", "CSMC_VARIABLES", "FSMC_VARIABLES"]

_STATES = ("theta", "q1", "theta_dot", "q1_dot")

_INPUTS = (
    Variable("theta", "input", 0.0, "Hub angle (true or estimated)", "rad"),
    Variable("q1", "input", 0.0, "First modal coordinate q21 (true or estimated)", "m"),
    Variable("theta_dot", "input", 0.0, "Hub angular rate (true or estimated)", "rad/s"),
    Variable("q1_dot", "input", 0.0, "Rate of q21 (true or estimated)", "m/s"),
)

_COMMON_OUTPUTS = (
    Variable("tau", "output", 0.0, "Hub torque at the sample instant (0 before t_on)", "N.m",
             depends_on=_STATES),
    Variable("s", "output", 0.0, "Sliding variable s = thetadot + lambda (theta - theta_d)",
             "rad/s", depends_on=("theta", "theta_dot")),
    Variable("phi", "output", 0.0, "Boundary-layer thickness Phi (internal state, eq. 22)",
             "rad/s", depends_on=()),
)


def _common_parameters(F3: float) -> tuple[Variable, ...]:
    return (
        Variable("theta_d", "parameter", math.pi / 2, "Hub-angle set-point (must not be 0)",
                 "rad"),
        Variable("lambda", "parameter", 40.0, "Sliding-surface slope lambda", "1/s"),
        Variable("F3", "parameter", F3, "Bound F3 on |g_r1 - ghat_r1| (eq. 11)", "rad/s2"),
        Variable("t_on", "parameter", 0.02, "Activation time: the torque is 0 before it", "s"),
    )


CSMC_VARIABLES = (
    *_INPUTS,
    *_COMMON_OUTPUTS,
    *_common_parameters(12.5),
    Variable("eta", "parameter", 11.0, "Reaching gain eta (eq. 17-18)", "rad/s2"),
)


def _fis_parameters(prefix: str, what: str, centres, sets: dict) -> list[Variable]:
    rows = [
        Variable(f"{prefix}_c{i}", "parameter", float(c),
                 f"{what}-FIS input centre of {term}", None)
        for i, (c, term) in enumerate(
            zip(centres, ("NLarge", "NSmall", "Zero", "PSmall", "PLarge"), strict=True))
    ]
    for set_name, tri in sets.items():
        for corner, value in zip("abc", tri, strict=True):
            rows.append(Variable(f"{prefix}_{set_name}_{corner}", "parameter", float(value),
                                 f"{what}-FIS output '{set_name}', triangle corner {corner}",
                                 "rad/s2"))
    return rows


FSMC_VARIABLES = (
    *_INPUTS,
    *_COMMON_OUTPUTS,
    Variable("eta", "output", 0.0, "Fuzzy-tuned eta (eta-FIS of e_n)", "rad/s2",
             depends_on=("theta",)),
    Variable("alpha", "output", 0.0, "alpha-FIS output (used by the V2 law only)", "rad/s2",
             depends_on=("theta", "theta_dot")),
    Variable("w", "output", 0.0, "V2 weight w (internal state, eq. 27)", None, depends_on=()),
    *_common_parameters(7.5),
    Variable("v2_enabled", "parameter", False,
             "Use the V2 law (eq. 23-27) inside its activation window", type="Boolean"),
    Variable("v2_window", "parameter", 1,
             f"V2 activation window reading: 1 = {V2_WINDOWS[1]}, 2 = {V2_WINDOWS[2]}",
             type="Integer"),
    *_fis_parameters("eta", "eta", ETA_INPUT_CENTRES, {"small": ETA_SMALL, "large": ETA_LARGE}),
    *_fis_parameters("alpha", "alpha", ALPHA_INPUT_CENTRES,
                     {"zero": ALPHA_ZERO, "large": ALPHA_LARGE}),
)


class _ControllerSlave(TableSlave):
    """Shared slave logic: outputs follow the inputs, states advance in do_step."""

    OUTPUTS: tuple[str, ...] = ("tau", "s", "phi")
    _dirty = True
    _out = None
    _out_time = math.nan

    def _smc_parameters(self) -> SmcParameters:
        return SmcParameters(
            theta_d=float(self.theta_d), lam=float(getattr(self, "lambda")),
            eta=float(getattr(self, "eta", 0.0)) if "eta" in self._parameters else 0.0,
            F3=float(self.F3), t_on=float(self.t_on),
        )

    def _make_core(self) -> SlidingModeCore:
        raise NotImplementedError

    def build_core(self) -> None:
        try:
            self.core = self._make_core()
        except ValueError as exc:
            raise FmuError(str(exc)) from None

    def _state(self) -> tuple[float, float, float, float]:
        x = (float(self.theta), float(self.q1), float(self.theta_dot), float(self.q1_dot))
        for name, value in zip(_STATES, x, strict=True):
            if not math.isfinite(value):
                raise FmuError(f"input {name} = {value!r}: must be finite")
        return x

    def _write(self, out) -> None:
        self.tau, self.s, self.phi = out.tau, out.s, out.phi

    def refresh_outputs(self) -> None:
        try:
            x = self._state()
        except FmuError:
            return
        self._write(self.core.evaluate(self.time, x))
        self._dirty = True

    @guarded
    def set_real(self, vrs: Iterable[int], values: Iterable[float]) -> None:
        self._set(vrs, values, float)
        if self.initialised:
            self._state()  # a non-finite input is an error here, never a NaN torque
            self._dirty = True

    def get_real(self, vrs: Iterable[int]) -> list[float]:
        if self.initialised and self._dirty and not self.failed:
            # Direct feedthrough: the outputs at t_k follow the inputs set at t_k.
            try:
                self._refresh()
            except BaseException as exc:  # noqa: BLE001 - nothing may cross the FMI boundary
                self.failed = True
                self.log(f"{self.instance_name} at t = {self.time:.9g} s: {exc}",
                         Fmi2Status.error)
        return super().get_real(vrs)

    def _refresh(self) -> None:
        self._out = self.core.evaluate(self.time, self._state())
        self._out_time = self.time
        self._dirty = False
        self._write(self._out)

    def step(self, current_time: float, step_size: float) -> None:
        x = self._state()
        cached = self._out if (not self._dirty and self._out_time == current_time) else None
        self.core.advance(current_time, step_size, x, cached)
        # Outputs at t_k + h (new Phi, w) are recomputed when next read.
        self._dirty = True


class FlexlinkCsmc(_ControllerSlave):
    """Conventional sliding-mode controller (eq. 9-22) of Chalhoub et al. (2006)."""

    VARIABLES = CSMC_VARIABLES
    description = (
        "Conventional sliding-mode hub-angle controller with a time-varying boundary layer "
        "(eq. 9-22) for the flexible link of Chalhoub et al., J. Sound Vib. 291 (2006) 437-461"
    )

    def _make_core(self) -> SlidingModeCore:
        return SlidingModeCore(self._smc_parameters())


class FlexlinkFsmc(_ControllerSlave):
    """Fuzzy-tuned sliding-mode controller (eta-FIS, optional V2 law) of Chalhoub et al."""

    VARIABLES = FSMC_VARIABLES
    description = (
        "Fuzzy-tuned sliding-mode hub-angle controller (eta-FIS, optional V2 law with the "
        "alpha-FIS, eq. 9-27) for the flexible link of Chalhoub et al., J. Sound Vib. 291 "
        "(2006) 437-461"
    )

    def _fis_args(self, prefix: str, sets: tuple[str, str]):
        centres = tuple(float(getattr(self, f"{prefix}_c{i}")) for i in range(5))
        tris = [tuple(float(getattr(self, f"{prefix}_{name}_{c}")) for c in "abc")
                for name in sets]
        return centres, tris

    def _make_core(self) -> SlidingModeCore:
        centres, (small, large) = self._fis_args("eta", ("small", "large"))
        eta_fis = default_eta_fis(centres, small, large)
        centres, (zero, large) = self._fis_args("alpha", ("zero", "large"))
        alpha_fis = default_alpha_fis(centres, zero, large)
        v2 = V2Settings(enabled=bool(self.v2_enabled), window=int(self.v2_window))
        return SlidingModeCore(self._smc_parameters(), eta_fis=eta_fis, alpha_fis=alpha_fis,
                               v2=v2)

    def _write(self, out) -> None:
        self.tau, self.s, self.phi = out.tau, out.s, out.phi
        self.eta, self.alpha, self.w = out.eta, out.alpha, out.w
