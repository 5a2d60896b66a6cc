"""The controller FMUs: conventional (CSMC) and fuzzy-tuned (FSMC) sliding-mode control.

Both are sampled-data controllers: the communication step is the sampling
period. The torque at a communication point ``t_k`` is a direct function of the
four state inputs at ``t_k`` (direct feedthrough, declared in the model
description), so the outputs are recomputed when they are read after an input
was set (at most one evaluation per sample, reused by ``fmi2DoStep``); the
internal states (the boundary-layer thickness Phi and the V2 weight w) advance
only in ``fmi2DoStep``, with the inputs of ``t_k`` held.

Time stamps: with ``state_time`` connected (the observer's ``estimate_time`` or
the plant's ``sample_time``) the controller sees how many steps late the master
hands it its state (0 on flexlink's Gauss-Seidel and on a step-then-pass master,
1 on a Jacobi one) and takes the law at the state predicted to the time its torque
takes effect over those steps, with the torques held over them: the same parameters
serve every master. That time is its own, less the plant's ``torque_lead`` (a
master that steps the controller before the plant applies each torque a step
before the time it was made for). ``predict_steps`` is then not used. One step
late, the torque also gets the core's lag correction
(:meth:`SlidingModeCore.lag_torque`, from the inputs of the two latest samples).

With ``predict_steps = 1`` (for a master that passes the torque on one step
late, e.g. a Jacobi one) ``fmi2DoStep`` also predicts the state at ``t_k+1``, and
the outputs from then on are the law at the predicted state: setting an input no
longer changes them (the declared feedthrough is then a superset).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

from ..skeleton import FmuError, ParameterProblem, TableSlave, Variable, strictly_above
from .fuzzy import (
    ALPHA_INPUT_CENTRES,
    ALPHA_LARGE,
    ALPHA_ZERO,
    ETA_INPUT_CENTRES,
    ETA_LARGE,
    ETA_SMALL,
    default_alpha_fis,
    default_eta_fis,
    fis_problems,
)
from .sliding import (
    PREDICT_STEPS,
    THETA_D_MAX,
    V2_WINDOWS,
    ControlOutput,
    SlidingModeCore,
    SmcParameters,
    V2Settings,
)

__all__ = ["FlexlinkCsmc", "FlexlinkFsmc", "CSMC_VARIABLES", "FSMC_VARIABLES",
           "check_csmc_parameters", "check_fsmc_parameters"]

#: The most steps of lag a controller predicts its time-stamped state inputs over.
_MAX_LAG = 3

_STATES = ("theta", "q1", "theta_dot", "q1_dot", "state_time")

_INPUTS = (
    Variable("theta", "input", 0.0, "Hub angle (true or estimated)", "rad"),
    Variable("q1", "input", 0.0, "First modal coordinate q1, the paper's q21 (true or "
             "estimated)", "m"),
    Variable("theta_dot", "input", 0.0, "Hub angular rate (true or estimated)", "rad/s"),
    Variable("q1_dot", "input", 0.0, "Rate of q1 (true or estimated)", "m/s"),
    Variable("state_time", "input", -1.0,
             "Time stamp of the four state inputs: the time they are for (the observer's "
             "estimate_time or the plant's sample_time); negative: none (they are then taken "
             "as of the controller's time, predict_steps applies)", "s"),
    Variable("torque_lead", "input", 0.0,
             "How early the plant applies this controller's torque (the plant's "
             "torque_lead): the torque made for t is held from t - torque_lead", "s"),
)

_COMMON_OUTPUTS = (
    Variable("tau", "output", 0.0, "Hub torque at the sample instant (0 before t_on)", "N.m",
             depends_on=_STATES),
    Variable("s", "output", 0.0, "Sliding variable s = thetadot + lambda (theta - theta_d)",
             "rad/s", depends_on=("theta", "theta_dot", "state_time")),
    Variable("phi", "output", 0.0, "Boundary-layer thickness Phi (internal state, eq. 22)",
             "rad/s", depends_on=()),
    Variable("tau_time", "output", 0.0,
             "Time stamp of tau: the time it was made for (the controller's time)", "s",
             depends_on=()),
)


def _common_parameters(F3: float) -> tuple[Variable, ...]:
    return (
        # any angle but 0 (the validator): the hub turns freely in its plane
        Variable("theta_d", "parameter", math.pi / 2, "Hub-angle set-point (must not be 0)",
                 "rad", min=-THETA_D_MAX, max=THETA_D_MAX),
        Variable("lambda", "parameter", 40.0, "Sliding-surface slope lambda (> 0)", "1/s",
                 min=0.0),
        Variable("F3", "parameter", F3, "Bound F3 on |g_r1 - ghat_r1| (eq. 11)", "rad/s2",
                 min=0.0),
        Variable("t_on", "parameter", 0.02, "Activation time: the torque is 0 before it", "s",
                 min=0.0),
        Variable("coupling_scale", "parameter", 1.0,
                 "Factor on the nominal drift ghat_r1 in the equivalent control (1: the "
                 "paper's eq. 10)", None, min=0.0),
        Variable("modal_damping", "parameter", 0.0,
                 "Hub-acceleration term per unit q1_dot added to the equivalent control's "
                 "model drift [rad/s2 per m/s] (0: the paper's)", None),
        Variable("hub_damping", "parameter", 0.0,
                 "Added to lambda on the hub-rate error in the equivalent control (0: the "
                 "paper's)", "1/s", min=0.0),
        Variable("rigid_feedforward", "parameter", 0.0,
                 "Factor on the feedforward (J0 - 1/b1) thetaddot_r along the approach "
                 "reference (0: the paper's)", None),
        Variable("approach_time", "parameter", 0.0,
                 "0: the set-point theta_d from the switch-on (the paper's); > 0: a "
                 "minimum-jerk reference from the angle at the switch-on to theta_d in this "
                 "time", "s", min=0.0),
        Variable("lag_correction", "parameter", True,
                 "With stamped state inputs one step late: add the lag correction (the "
                 "design model's one-step prediction error times a gain designed for the "
                 "step); false: the law at the predicted state alone", type="Boolean"),
        Variable("predict_steps", "parameter", 0,
                 "0: the law at the inputs; 1: at the state doStep predicts one step ahead "
                 "(one-mode nominal model, ZOH, the torque held) for masters that delay the "
                 "torque a step", type="Integer", min=min(PREDICT_STEPS), max=max(PREDICT_STEPS)),
        Variable("state_model_modes", "parameter", 0,
                 "With stamped state inputs late: the model they are brought to the "
                 "controller's time on; 0: the design model (one mode, with the lag "
                 "correction); 1 or 2: the test bed with that many modes, its other modes "
                 "estimated from the inputs (the plant's true states)", type="Integer",
                 min=0, max=2),
    )


CSMC_VARIABLES = (
    *_INPUTS,
    *_COMMON_OUTPUTS,
    *_common_parameters(12.5),
    Variable("eta", "parameter", 11.0, "Reaching gain eta (eq. 17-18)", "rad/s2", min=0.0),
)


def _fis_parameters(prefix: str, what: str, centres, sets: dict,
                    output_min: float | None = None) -> list[Variable]:
    # Centres strictly increasing, triangles a <= b <= c with a < c, output sets
    # not overlapping: the validator (fuzzy.fis_problems).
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
                                 "rad/s2", min=output_min))
    return rows


FSMC_VARIABLES = (
    *_INPUTS,
    *_COMMON_OUTPUTS,
    Variable("eta", "output", 0.0, "Fuzzy-tuned eta (eta-FIS of e_n)", "rad/s2",
             depends_on=("theta", "state_time")),
    Variable("alpha", "output", 0.0, "alpha-FIS output (used by the V2 law only)", "rad/s2",
             depends_on=("theta", "theta_dot", "state_time")),
    Variable("w", "output", 0.0, "V2 weight w (internal state, eq. 27)", None, depends_on=()),
    *_common_parameters(7.5),
    Variable("v2_enabled", "parameter", False,
             "Use the V2 law (eq. 23-27) inside its activation window", type="Boolean"),
    Variable("v2_window", "parameter", 1,
             f"V2 activation window reading: 1 = {V2_WINDOWS[1]}, 2 = {V2_WINDOWS[2]}",
             type="Integer", min=min(V2_WINDOWS), max=max(V2_WINDOWS)),
    # eta is a reaching gain (>= 0): so are the corners of its output sets
    *_fis_parameters("eta", "eta", ETA_INPUT_CENTRES, {"small": ETA_SMALL, "large": ETA_LARGE},
                     output_min=0.0),
    *_fis_parameters("alpha", "alpha", ALPHA_INPUT_CENTRES,
                     {"zero": ALPHA_ZERO, "large": ALPHA_LARGE}),
)


def _check_common(values: Mapping[str, Any]) -> list[ParameterProblem]:
    problems = []
    if values.get("theta_d") == 0.0:
        problems.append(ParameterProblem(
            "theta_d", values["theta_d"],
            "must not be 0: the normalised error e_n = (theta_d - theta)/theta_d and the "
            "normalised s_n = (s0 - s)/s0 are undefined for a zero set-point"))
    return problems + strictly_above(values, ("lambda",), 0.0, "the sliding surface's slope")


def check_csmc_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
    """The CSMC's validator: theta_d != 0, lambda > 0."""
    return _check_common(values)


def _fis_names(prefix: str, lower: str, upper: str) -> list[str]:
    """Parameter names in the order of :func:`fis_problems`' flat index."""
    return ([f"{prefix}_c{i}" for i in range(5)]
            + [f"{prefix}_{name}_{corner}" for name in (lower, upper) for corner in "abc"])


def check_fsmc_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
    """The FSMC's validator: the CSMC's, and both fuzzy systems well formed."""
    problems = _check_common(values)
    # lower output set first, as default_eta_fis / default_alpha_fis build them
    for what, names in (("eta", _fis_names("eta", "small", "large")),
                        ("alpha", _fis_names("alpha", "large", "zero"))):
        flat = [values.get(n) for n in names]
        if all(isinstance(v, float) and math.isfinite(v) for v in flat):
            problems += [ParameterProblem(names[i], flat[i], f"{what}-FIS {text}")
                         for i, text in fis_problems(flat[:5], (flat[5:8], flat[8:]))]
    return problems


class _ControllerSlave(TableSlave):
    """Shared slave logic: outputs follow the inputs, states advance in do_step."""

    #: The core's evaluation at the current sample (inputs and states of t_k):
    #: refresh_outputs makes it whenever the inputs or the sample changed, so the
    #: step reuses it and the control law runs once per sample.
    _evaluation: ControlOutput | None = None
    #: The sample of ``_evaluation`` when it is the law at a prediction (which the
    #: inputs of the sample do not change).
    _predicted_at: float = math.nan
    #: ``(x, tau, h)`` of the ``predict_steps`` prediction a stamped step left to make.
    _pending_prediction: tuple | None = None

    def exponentials_later(self, step: float) -> None:
        """The lag correction's design at ``step``, made anew (build time: its matrix
        exponentials are shipped, so a run on a lagging master imports no scipy)."""
        self.core.design_lag_gain(step)  # past the process's cache of designs
        self.core.lag_gain(step)  # and its predictor's matrices

    def _smc_parameters(self) -> SmcParameters:
        return SmcParameters(
            theta_d=float(self.theta_d), lam=float(getattr(self, "lambda")),
            eta=float(getattr(self, "eta", 0.0)) if "eta" in self._layout.parameters else 0.0,
            F3=float(self.F3), t_on=float(self.t_on),
            coupling_scale=float(self.coupling_scale), modal_damping=float(self.modal_damping),
            approach_time=float(self.approach_time), hub_damping=float(self.hub_damping),
            rigid_feedforward=float(self.rigid_feedforward),
        )

    def _make_core(self) -> SlidingModeCore:
        raise NotImplementedError

    def build_core(self) -> None:
        try:
            self.core = self._make_core()
        except ValueError as exc:
            raise FmuError(str(exc)) from None
        self._made_at = math.nan
        self._step = 0.0
        self._law_state, self._law_time = self._inputs(), self.time
        self._torques: deque[tuple[float, float]] = deque(maxlen=_MAX_LAG)
        #: ``(state_time, state inputs)`` of the latest torque made from stamped inputs.
        self._received: tuple[float, tuple[float, float, float, float]] | None = None
        #: Per step size: whether the lag correction is added (see :meth:`_lag_applies`).
        self._lag_correction_at: dict[float, bool] = {}

    def on_inputs_changed(self, names: Sequence[str]) -> None:
        if all(map(math.isfinite, map(self.__dict__.__getitem__, names))):
            return
        for name in names:  # a non-finite input is an error here, never a NaN torque
            value = getattr(self, name)
            if not math.isfinite(value):
                raise FmuError(f"input {name} = {value!r}: must be finite")

    def _inputs(self) -> tuple[float, float, float, float]:
        return (self.theta, self.q1, self.theta_dot, self.q1_dot)

    def _write(self, out: ControlOutput) -> None:
        self.tau, self.s, self.phi = out.tau, out.s, out.phi

    def refresh_outputs(self) -> None:
        if self.state_time >= 0.0:
            if self._made_at != self.time:  # once per sample (see _refresh_stamped)
                self._refresh_stamped()
            return
        core = self.core
        if self._pending_prediction is not None:
            self._settle_prediction()
        state = core.predicted
        if state is None:
            # Direct feedthrough: the outputs at t_k follow the inputs set at t_k.
            state = self._inputs()
        elif self._predicted_at == self.time:
            return  # the law at the prediction: the inputs set since change nothing
        else:
            self._predicted_at = self.time
        # core.output(t, inputs), written out: this is the hot path of every sample
        self._evaluation = out = core.evaluate(self.time, state)
        self._write(out)

    def _refresh_stamped(self) -> None:
        """The outputs at the controller's time from time-stamped state inputs.

        The torque at ``t_k`` is made once, at the first evaluation at ``t_k`` (a master
        that reads the outputs before it sets the inputs of ``t_k`` has handed it on
        already), from the inputs predicted over the steps they are late with the
        torques held over those steps (:meth:`SlidingModeCore.state_after`). Inputs
        from a later time (a master that passes outputs on before this FMU steps) are
        the next sample's: the torque at ``t_k`` stays."""
        t = self._made_at = self.time
        x = received = (self.theta, self.q1, self.theta_dot, self.q1_dot)
        h = self._step
        effect = t  # when the plant starts to hold the torque made now
        start = self.state_time
        lead = self.torque_lead
        correction = 0.0
        if h > 0.0 and (start != t or lead):  # on time: nothing to bring forward
            lead = max(-_MAX_LAG, min(_MAX_LAG, round(lead / h))) if lead else 0
            effect = t - lead * h if lead else t
            lag = round((effect - start) / h)
            if lag == 1:  # a Jacobi master's lag: one torque, no list to build
                x = self.core.state_after_one(x, self._torque_at(start + lead * h, h), h, start)
            elif lag > 0:
                x = self.core.state_after(x, [self._torque_at(start + (i + lead) * h, h)
                                              for i in range(min(lag, _MAX_LAG))], h, start)
            previous = self._received
            if (lag == 1 and previous is not None and self._lag_applies(h)
                    and abs(start - h - previous[0]) < 0.5 * h):
                correction = self.core.lag_torque(
                    effect, received, previous[1],
                    self._torque_at(start + (lead - 1) * h, h), h)
        self._received = (start, received)
        # the law at the state and the time the torque meets (switch-on, reference)
        self._law_state, self._law_time = x, effect
        self._evaluation = out = self.core.evaluate(effect, x)
        if correction:
            out = self._evaluation = out._replace(tau=out.tau + correction)
        self._write(out)
        self._torques.append((t, out.tau))

    def _lag_applies(self, h: float) -> bool:
        """``lag_correction`` and a correction designed non-zero at ``h`` (once per step
        size: the design's gain is zero where it does not help)."""
        applies = self._lag_correction_at.get(h)
        if applies is None:
            applies = self._lag_correction_at[h] = (bool(self.lag_correction)
                                                    and self.core.lag_applies(h))
        return applies

    @property
    def tau_time(self) -> float:
        """The torque's time stamp: the controller's own time."""
        return self.time

    def _torque_at(self, t: float, h: float) -> float:
        """The torque this controller made for ``t`` (0 before its first output)."""
        torques = self._torques
        if torques and torques[-1][0] <= t + 0.5 * h:  # the latest: one step of lag
            return torques[-1][1]
        for time, tau in reversed(torques):
            if time <= t + 0.5 * h:
                return tau
        return 0.0

    def step(self, current_time: float, step_size: float) -> None:
        # Outputs at t_k + h (new Phi, w) are computed when next needed.
        if self.state_time >= 0.0:
            self._step = step_size
            self._advance_stamped(step_size)
            return
        if self._pending_prediction is not None:
            self._settle_prediction()
        self.core.advance(current_time, step_size, self._inputs(), self._evaluation)

    def _advance_stamped(self, h: float) -> None:
        """The core's step from the law made by :meth:`_refresh_stamped`.

        With ``predict_steps = 1`` the core also predicts the state one step ahead,
        which the law at stamped inputs never uses once the core latched its start
        (``theta_start``, ``s0``, which take it): that prediction is then left to
        :meth:`_settle_prediction`, made only if the inputs stop being stamped."""
        core = self.core
        predictor = core.predictor
        if predictor is None or core.theta_start is None or core.s0 is None:
            core.advance(self._law_time, h, self._law_state, self._evaluation)
            return
        core.predictor = None
        try:
            out = core.advance(self._law_time, h, self._law_state, self._evaluation)
        finally:
            core.predictor = predictor
        self._pending_prediction = (self._law_state, out.tau, h)

    def _settle_prediction(self) -> None:
        """Make the prediction :meth:`_advance_stamped` left (the same arguments, the same
        state as the core's own step would have made)."""
        x, tau, h = self._pending_prediction
        self._pending_prediction = None
        self.core.predicted = self.core.predictor.predict(x, tau, h)


class FlexlinkCsmc(_ControllerSlave):
    """Conventional sliding-mode controller (eq. 9-22) of Chalhoub et al. (2006)."""

    VARIABLES = CSMC_VARIABLES
    description = (
        "Conventional sliding-mode hub-angle controller with a time-varying boundary layer "
        "(eq. 9-22) for the flexible link of Chalhoub et al., J. Sound Vib. 291 (2006) 437-461"
    )
    check_parameters = staticmethod(check_csmc_parameters)

    def _make_core(self) -> SlidingModeCore:
        return SlidingModeCore(self._smc_parameters(), predict_steps=int(self.predict_steps),
                               state_model_modes=int(self.state_model_modes))


class FlexlinkFsmc(_ControllerSlave):
    """Fuzzy-tuned sliding-mode controller (eta-FIS, optional V2 law) of Chalhoub et al."""

    VARIABLES = FSMC_VARIABLES
    description = (
        "Fuzzy-tuned sliding-mode hub-angle controller (eta-FIS, optional V2 law with the "
        "alpha-FIS, eq. 9-27) for the flexible link of Chalhoub et al., J. Sound Vib. 291 "
        "(2006) 437-461"
    )
    check_parameters = staticmethod(check_fsmc_parameters)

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
                               v2=v2, predict_steps=int(self.predict_steps),
                               state_model_modes=int(self.state_model_modes))

    def _write(self, out) -> None:
        self.tau, self.s, self.phi = out.tau, out.s, out.phi
        self.eta, self.alpha, self.w = out.eta, out.alpha, out.w
