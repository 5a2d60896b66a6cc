"""Sliding-mode controllers of Chalhoub et al. (2006), section 3, without FMI.

The design equation is ``thetaddot = g_r1(x) + b1(q) tau`` (eq. 9) with the exact
``b1`` and the nominal drift ``ghat_r1`` (eq. 10), both from
:class:`flexlink.nominal.DesignModel`. With ``x = (theta, q, thetadot, qdot)``:

- tracking error and sliding variable (eq. 12-13): ``e = theta - theta_d``,
  ``s = edot + lambda e`` (set-point: ``edot = thetadot``, ``xdd_d = 0``);
- equivalent control (eq. 14): ``tau_eq = b1^-1 (-ghat_r1 + xdd_d - lambda edot)``;
- boundary layer (eq. 19-22): ``tau = tau_eq - b1^-1 kbar sat(s / Phi)`` with
  ``kbar = k - Phidot``, ``k = eta + F3`` and ``Phidot + lambda Phi = k``. Hence
  ``kbar = lambda Phi``: eta acts on the torque only through Phi;
- FSMC: eta from the eta-FIS of the normalised error ``e_n = (theta_d - theta)/theta_d``;
- V2 law (eq. 23-27, optional): alpha from the alpha-FIS of ``s_n = (s0 - s)/s0``,
  ``wdot`` from eq. 27 taken as an equality, ``w`` integrated from it and ``kbar``
  from eq. 25. Algebraically eq. 25 with that ``wdot`` is ``kbar = alpha``: the
  law cannot brake (see model-facts.md); it is here, behind a switch, so that the
  claim is checked.

Sampled-data semantics: at a sample ``t_k`` the outputs are a function of the
inputs at ``t_k`` and of the internal states ``Phi_k``, ``w_k``
(:meth:`SlidingModeCore.evaluate`); :meth:`SlidingModeCore.advance` then moves the
states to ``t_k + h`` with ``k`` and ``wdot`` held (zero-order hold): Phi exactly
(``Phi' = k - lambda Phi`` is linear), w by an Euler step.

Lag compensation (:meth:`SlidingModeCore.state_after`): a controller whose state
inputs are time-stamped predicts them over the steps they are late, with the
torques it held over those steps, on the same model. One step late, the torque
also gets :meth:`SlidingModeCore.lag_torque`: the model's one-step prediction
error, seen between the two latest inputs, times a gain designed for the step on
the test-bed model (:func:`flexlink.nominal.lag_correction`); zero on time.

One-step prediction (``predict_steps = 1``, for masters that delay the torque
by a step, see :mod:`flexlink.orchestrator.schedules`): :meth:`SlidingModeCore.advance`
also predicts the state at ``t_k + h`` from the inputs at ``t_k`` and the torque
the controller holds over that step, on the one-mode nominal model linearised at
rest and sampled with a zero-order hold (:class:`flexlink.nominal.ZohPredictor`,
the model the observer is designed on); the outputs at ``t_k + h``
(:meth:`SlidingModeCore.output`) are then the law at that predicted state, not at
the inputs. Before the first step there is no prediction and the law is taken at
the inputs.

Initial boundary layer: ``Phi(0) = k(theta_d) / lambda``, the steady state of eq. 22
for the ``k`` evaluated at the set-point (``Phidot(0) = 0``, so ``kbar = k`` at the
start). With the CSMC's constant k this is what reproduces the paper's figures;
with the default eta-FIS ``k(theta_d) = k`` at the rest start too (e_n = 1 and
e_n = 0 both fire only "small").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from ...nominal import DesignModel, ZohPredictor, lag_correction, law_gain
from ..step_size import design_step, per_step
from .fuzzy import MamdaniFis
from .late_states import LinkStatePredictor, link_prediction_used

__all__ = [
    "SmcParameters",
    "V2Settings",
    "ControlOutput",
    "SlidingModeCore",
    "sat",
    "sliding_variable",
    "approach_reference",
    "normalised_error",
    "equivalent_torque",
    "boundary_layer_rate",
    "advance_boundary_layer",
    "v2_w_rate",
    "v2_kbar",
    "v2_window_active",
    "V2_WINDOWS",
    "PREDICT_STEPS",
]

#: Readings of "activated when the percentage (s0 - s)/s0 * 100 is between 33 % and
#: 2 %": 1 = that percentage (progress towards the surface) in [2, 33] %;
#: 2 = the remaining part s/s0 in [2, 33] % (progress in [67, 98] %).
V2_WINDOWS = {1: "progress in [2 %, 33 %]", 2: "remaining s/s0 in [2 %, 33 %]"}

#: Allowed values of ``predict_steps``: 0 (the law at the inputs), 1 (one step ahead).
PREDICT_STEPS = (0, 1)
#: The largest |theta_d| a controller accepts [rad]: ten turns of the hub. Far
#: beyond any move of the test bed, it keeps ``lambda * (theta - theta_d)`` and the
#: torque finite (1e308 overflowed at initialization).
THETA_D_MAX = 20 * math.pi

#: The lag corrections designed in this process, by step, law gain and link parameters
#: (each design takes tens of ms; every instance of a study's runs reuses it).
_LAG_GAINS: dict = {}

#: Tolerance on the activation instant, so that ``k * h`` rounding does not move it.
_TIME_TOL = 1e-9


def sat(x: float) -> float:
    """Saturation: ``x`` clipped to ``[-1, 1]`` (eq. 19)."""
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


def sliding_variable(theta: float, theta_dot: float, theta_d: float, lam: float):
    """Tracking error and sliding variable (eq. 12-13) for a set-point.

    Returns
    -------
    e, edot, s : float
        ``e = theta - theta_d``, ``edot = thetadot``, ``s = edot + lambda e``.
    """
    e = theta - theta_d
    return e, theta_dot, theta_dot + lam * e


def approach_reference(elapsed: float, start: float, target: float,
                       duration: float) -> tuple[float, float, float]:
    """The approach profile: ``(theta_r, thetadot_r, thetaddot_r)`` at ``elapsed`` seconds.

    A minimum-jerk move from ``start`` to ``target`` over ``duration`` [s]:
    ``theta_r = start + (target - start) p(u)``, ``p(u) = 10 u^3 - 15 u^4 + 6 u^5``,
    ``u = elapsed / duration`` clipped to ``[0, 1]``; rate and acceleration are zero
    at both ends, so the arm arrives without the braking that excites the link.
    """
    u = elapsed / duration
    if u <= 0.0:
        return start, 0.0, 0.0
    if u >= 1.0:
        return target, 0.0, 0.0
    span = target - start
    u2 = u * u
    p = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    dp = 30.0 * u2 * (1.0 - u) * (1.0 - u)
    ddp = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return start + span * p, span * dp / duration, span * ddp / (duration * duration)


def normalised_error(theta: float, theta_d: float) -> float:
    """``e_n = (theta_d - theta) / theta_d``, the eta-FIS input (theta_d != 0)."""
    return (theta_d - theta) / theta_d


def equivalent_torque(x, theta_d: float, lam: float, design: DesignModel,
                      b1: float | None = None, coupling_scale: float = 1.0,
                      modal_damping: float = 0.0, rate_d: float = 0.0,
                      acceleration_d: float = 0.0, hub_damping: float = 0.0) -> float:
    """Equivalent control of eq. 14, ``b1^-1 (-ghat_r1 + xdd_d - lambda edot)``, xdd_d = 0.

    The model term is ``coupling_scale ghat_r1 + modal_damping qdot``: the paper's
    (eq. 10) with ``coupling_scale = 1``, ``modal_damping = 0``; a robust design
    scales the elastic coupling down (a link softer than the model then cannot turn
    the cancellation into positive feedback) and damps the mode through ``qdot``
    (see :mod:`flexlink.designs`). ``rate_d``, ``acceleration_d``: the reference's
    rate and acceleration (0 for a set-point). ``hub_damping`` [1/s] adds to lambda
    on the rate error (0: the paper's). ``b1``: ``design.b1(q)`` if the caller has it
    already.
    """
    theta, q, theta_dot, q_dot = x
    g = coupling_scale * design.g_hat_r1(theta, q, theta_dot, q_dot) + modal_damping * q_dot
    return ((-g + acceleration_d - (lam + hub_damping) * (theta_dot - rate_d))
            / (design.b1(q) if b1 is None else b1))


def boundary_layer_rate(phi: float, k: float, lam: float) -> float:
    """``Phidot = k - lambda Phi`` (eq. 22)."""
    return k - lam * phi


def advance_boundary_layer(phi: float, k: float, lam: float, h: float) -> float:
    """Exact solution of eq. 22 over ``h`` with ``k`` held: ``Phi(t + h)``."""
    steady = k / lam
    return steady + (phi - steady) * math.exp(-lam * h)


def v2_w_rate(alpha, eta, F3, phi_dot, w, s, e, edot) -> float:
    """``wdot`` from eq. 27 taken as an equality.

    ``wdot = (alpha - eta + Phidot - F3)(1 + w e^2) / (|s| e^2) - 2 edot w / e``.
    Undefined for ``s = 0`` or ``e = 0``; the caller does not use V2 there.
    """
    e2 = e * e
    return (alpha - eta + phi_dot - F3) * (1.0 + w * e2) / (abs(s) * e2) - 2.0 * edot * w / e


def v2_kbar(eta, F3, phi_dot, w, w_dot, s, e, edot) -> float:
    """``kbar`` from eq. 25: ``eta - Phidot + F3 + |s| d ln(1 + w e^2)/dt``."""
    e2 = e * e
    return eta - phi_dot + F3 + abs(s) * (w_dot * e2 + 2.0 * e * edot * w) / (1.0 + w * e2)


def v2_window_active(s_n: float, window: int) -> bool:
    """Whether V2 is active at normalised sliding variable ``s_n`` (see :data:`V2_WINDOWS`)."""
    r = s_n if window == 1 else 1.0 - s_n
    return 0.02 <= r <= 0.33


@dataclass(frozen=True)
class SmcParameters:
    """Controller parameters.

    Parameters
    ----------
    theta_d : float
        Hub-angle set-point [rad]; must not be 0 (the normalised error divides by it).
    lam : float
        Sliding-surface slope lambda [1/s], > 0.
    eta : float
        Reaching gain eta [rad/s^2] of the CSMC (ignored when an eta-FIS is used).
    F3 : float
        Bound on ``|g_r1 - ghat_r1|`` [rad/s^2] (eq. 11).
    t_on : float
        Activation time [s]; the torque is 0 before it.
    coupling_scale : float
        Factor on the nominal drift ``ghat_r1`` in the equivalent control (1: the
        paper's); >= 0.
    modal_damping : float
        Hub-acceleration term per unit ``qdot`` added to the model drift
        [rad/(s^2 m/s)] (0: the paper's).
    hub_damping : float
        Added to lambda on the hub-rate error in the equivalent control [1/s]
        (0: the paper's); >= 0.
    rigid_feedforward : float
        Factor on the feedforward torque ``(J0 - 1/b1(0)) thetaddot_r`` that moves
        the link with the hub along the approach reference (``J0``: the design
        model's rigid inertia; 0: the paper's, whose full cancellation of the
        coupling supplies it); the robust design gives ``1 - coupling_scale``.
    approach_time : float
        0 (the paper's): the set-point ``theta_d`` is the reference from the
        switch-on. > 0: the reference moves from the hub angle at the switch-on to
        ``theta_d`` along :func:`approach_reference` in this many seconds.
    """

    theta_d: float = math.pi / 2
    lam: float = 40.0
    eta: float = 11.0
    F3: float = 12.5
    t_on: float = 0.02
    coupling_scale: float = 1.0
    modal_damping: float = 0.0
    approach_time: float = 0.0
    hub_damping: float = 0.0
    rigid_feedforward: float = 0.0

    def validate(self) -> None:
        """Raise ValueError naming every bad parameter."""
        problems = []
        if not self.coupling_scale >= 0.0:
            problems.append(f"coupling_scale = {self.coupling_scale!r}: must be >= 0")
        if not (math.isfinite(self.approach_time) and self.approach_time >= 0.0):
            problems.append(f"approach_time = {self.approach_time!r}: must be finite and >= 0")
        if not (math.isfinite(self.hub_damping) and self.hub_damping >= 0.0):
            problems.append(f"hub_damping = {self.hub_damping!r}: must be finite and >= 0")
        if not math.isfinite(self.rigid_feedforward):
            problems.append(f"rigid_feedforward = {self.rigid_feedforward!r}: must be finite")
        if not math.isfinite(self.modal_damping):
            problems.append(f"modal_damping = {self.modal_damping!r}: must be finite")
        for name in ("theta_d", "lam", "eta", "F3", "t_on"):
            value = getattr(self, name)
            if not math.isfinite(value):
                problems.append(f"{name} = {value!r}: must be finite")
        if self.theta_d == 0.0:
            problems.append(
                "theta_d = 0.0: the normalised error e_n = (theta_d - theta)/theta_d and the "
                "normalised s_n = (s0 - s)/s0 are undefined for a zero set-point"
            )
        if not self.lam > 0.0:
            problems.append(f"lambda = {self.lam!r}: must be > 0")
        if not self.eta >= 0.0:
            problems.append(f"eta = {self.eta!r}: must be >= 0")
        if not self.F3 >= 0.0:
            problems.append(f"F3 = {self.F3!r}: must be >= 0")
        if problems:
            raise ValueError("; ".join(problems))


@dataclass(frozen=True)
class V2Settings:
    """The V2 law switch: off by default; ``window`` selects a reading (1 or 2)."""

    enabled: bool = False
    window: int = 1

    def validate(self) -> None:
        if self.window not in V2_WINDOWS:
            raise ValueError(f"v2_window = {self.window!r}: allowed are 1 ({V2_WINDOWS[1]}) "
                             f"and 2 ({V2_WINDOWS[2]})")


class ControlOutput(NamedTuple):
    """Everything the controller computes at one sample."""

    tau: float
    s: float
    phi: float
    eta: float
    alpha: float
    w: float
    kbar: float
    k: float
    phi_dot: float
    w_dot: float
    v2_active: bool


class SlidingModeCore:
    """CSMC (constant eta) or FSMC (eta-FIS, optional V2 law), sample by sample.

    Parameters
    ----------
    params : SmcParameters
        Set-point, gains, activation time.
    design : DesignModel, optional
        Exact ``b1`` and nominal ``ghat_r1``; the paper's by default.
    eta_fis : MamdaniFis, optional
        The eta-FIS; ``None`` gives the CSMC (eta constant).
    alpha_fis : MamdaniFis, optional
        The alpha-FIS; needed for V2, evaluated for inspection when given.
    v2 : V2Settings, optional
        The V2 switch (off by default).
    predict_steps : int, optional
        0 (default): the outputs at ``t_k`` are the law at the inputs of ``t_k``.
        1: the law at the state predicted one step ahead (see the module notes).

    Notes
    -----
    ``s0`` (for ``s_n``) is ``s`` at the first sample that :meth:`advance` sees
    (at the state the law is taken at); before it, ``s_n = 0``. If ``s0 = 0``
    (started on the surface), ``s_n = 0``.
    """

    def __init__(
        self,
        params: SmcParameters,
        design: DesignModel | None = None,
        eta_fis: MamdaniFis | None = None,
        alpha_fis: MamdaniFis | None = None,
        v2: V2Settings | None = None,
        predict_steps: int = 0,
        state_model_modes: int = 0,
    ) -> None:
        params.validate()
        if isinstance(state_model_modes, bool) or state_model_modes not in (0, 1, 2):
            raise ValueError(f"state_model_modes = {state_model_modes!r}: allowed are 0 (the "
                             "design model), 1 and 2 (the test bed with that many modes)")
        v2 = v2 or V2Settings()
        v2.validate()
        if isinstance(predict_steps, bool) or predict_steps not in PREDICT_STEPS:
            raise ValueError(f"predict_steps = {predict_steps!r}: allowed are 0 (the law at "
                             "the inputs) and 1 (the law one step ahead)")
        if v2.enabled and (eta_fis is None or alpha_fis is None):
            raise ValueError("the V2 law needs both the eta-FIS and the alpha-FIS")
        self.params = params
        self.design = design or DesignModel()
        self.eta_fis = eta_fis
        self.alpha_fis = alpha_fis
        self.v2 = v2
        self.phi = self.k_of(params.theta_d) / params.lam
        self.w = 0.0
        self.s0: float | None = None
        #: The hub angle at the switch-on, where the approach reference starts.
        self.theta_start: float | None = None
        #: ``J0 - 1/b1(0)``: the rigid inertia of the link beyond the hub's own.
        self._link_inertia = self.design.link.hub_inertia - 1.0 / self.design.b1(0.0)
        self.predict_steps = predict_steps
        self.predictor = ZohPredictor(self.design) if predict_steps else None
        #: The predictor of :meth:`state_after` (made on first use).
        self._lag_predictor: ZohPredictor | None = self.predictor
        #: The state predicted for the current sample (``predict_steps = 1``, after a step).
        self.predicted: tuple[float, float, float, float] | None = None
        #: The lag correction's rows per step size (see :meth:`_lag_rows`).
        self._lag_gains: dict[float, tuple] = {}
        #: The model late state inputs are predicted on: 0, the design model; 1 or 2, the
        #: test bed with that many modes (the plant's true states, :mod:`.late_states`).
        self.state_model_modes = state_model_modes
        self._link_predictors: dict[float, LinkStatePredictor | None] = {}

    def eta_of(self, theta: float) -> float:
        """eta at hub angle ``theta``: constant (CSMC) or from the eta-FIS."""
        if self.eta_fis is None:
            return self.params.eta
        return self.eta_fis(normalised_error(theta, self.params.theta_d))

    def k_of(self, theta: float) -> float:
        """``k = eta + F3`` (eq. 18) at hub angle ``theta``."""
        return self.eta_of(theta) + self.params.F3

    def evaluate(self, t: float, x) -> ControlOutput:
        """Outputs at sample time ``t`` for the state ``x = (theta, q, thetadot, qdot)``.

        Pure in the internal states (Phi, w, s0 are not changed).
        """
        p = self.params
        theta, q, theta_dot, q_dot = x
        active = t >= p.t_on - _TIME_TOL
        if p.approach_time > 0.0:
            start = theta if self.theta_start is None else self.theta_start
            ref, ref_rate, ref_acc = approach_reference(t - p.t_on, start, p.theta_d,
                                                        p.approach_time)
            # the same surface about the moving reference
            e, edot, s = sliding_variable(theta, theta_dot - ref_rate, ref, p.lam)
        else:
            ref_rate = ref_acc = 0.0
            e, edot, s = sliding_variable(theta, theta_dot, p.theta_d, p.lam)
        eta = self.eta_of(theta)
        k = eta + p.F3
        phi = self.phi
        phi_dot = boundary_layer_rate(phi, k, p.lam)
        s0 = s if self.s0 is None else self.s0
        s_n = (s0 - s) / s0 if s0 != 0.0 else 0.0
        alpha = self.alpha_fis(s_n) if self.alpha_fis is not None else 0.0
        v2_on = (
            self.v2.enabled and active and v2_window_active(s_n, self.v2.window)
            and abs(s) * e * e > 1e-300
        )
        if v2_on:
            w_dot = v2_w_rate(alpha, eta, p.F3, phi_dot, self.w, s, e, edot)
            kbar = v2_kbar(eta, p.F3, phi_dot, self.w, w_dot, s, e, edot)
        else:
            w_dot = 0.0
            kbar = k - phi_dot
        if active:
            b1 = self.design.b1(q)
            tau = (equivalent_torque(x, p.theta_d, p.lam, self.design, b1,
                                     p.coupling_scale, p.modal_damping, ref_rate, ref_acc,
                                     p.hub_damping)
                   + self._link_inertia * p.rigid_feedforward * ref_acc
                   - kbar * sat(s / phi) / b1)
        else:
            tau = 0.0
        if not math.isfinite(tau):
            raise FloatingPointError(f"the torque became non-finite ({tau!r}) at state {x!r}")
        return ControlOutput(tau, s, phi, eta, alpha, self.w, kbar, k, phi_dot, w_dot, v2_on)

    def state_after(self, x, torques, h: float,
                    time: float | None = None) -> tuple[float, float, float, float]:
        """The state ``len(torques)`` steps of ``h`` after ``x``, each torque held over its
        step: how a controller that sees its state inputs that many steps late (the
        master's lag, from their time stamp) brings them to its own time. The one-mode
        nominal model linearised at rest, zero-order hold (:class:`ZohPredictor`, the
        ``predict_steps`` prediction); no torques: ``x`` itself."""
        if not torques:
            return x
        test_bed = self._link_predictor_at(h) if self.state_model_modes else None
        if test_bed is not None:  # the test bed's own prediction, its other modes estimated
            return test_bed.state_after(x, math.nan if time is None else time, torques)
        predict = self._design_predictor().predict
        for tau in torques:
            x = predict(x, tau, h)
        return x

    def state_after_one(self, x, tau: float, h: float,
                        time: float | None = None) -> tuple[float, float, float, float]:
        """``state_after(x, (tau,), h, time)``: one step of lag (a Jacobi master's), the
        per-step case, without building the sequence."""
        test_bed = self._link_predictor_at(h) if self.state_model_modes else None
        if test_bed is not None:
            return test_bed.state_after(x, math.nan if time is None else time, (tau,))
        return self._design_predictor().predict(x, tau, h)

    def _design_predictor(self) -> ZohPredictor:
        """The design model's prediction over a late step (made at its first use)."""
        predictor = self._lag_predictor
        if predictor is None:
            predictor = self._lag_predictor = ZohPredictor(self.design)
        return predictor

    def lag_gain(self, h: float) -> tuple[float, float, float, float]:
        """The gain ``g`` of :meth:`lag_torque` for the step ``h``, designed on first use
        (:func:`flexlink.nominal.lag_correction` for this controller's linearised law;
        zero where that design is not used)."""
        return self._lag_rows(h)[0]

    def lag_applies(self, h: float) -> bool:
        """Whether :meth:`lag_torque` can be non-zero at the step ``h``: the design used
        its correction there (else ``g = 0`` and the law at the predicted state stands
        alone, so a caller skips the correction's inputs)."""
        return self._link_predictor_at(h) is None and any(self._lag_rows(h)[0])

    def _link_predictor_at(self, h: float) -> LinkStatePredictor | None:
        """The link's predictor at the step ``h`` where it is used: with
        ``state_model_modes``, where :func:`.late_states.link_prediction_used` says so (the
        paper's law at 1.5 and 2 ms on two modes; decided once per step size)."""
        if not self.state_model_modes:
            return None
        found = self._link_predictors.get(h, False)
        if found is False:  # one predictor (one prior) per design step
            step = design_step(h)
            found = self._link_predictors.get(step, False)
            if found is False:
                found = (LinkStatePredictor(self.state_model_modes, step)
                         if link_prediction_used(step, self._linear_gain(),
                                                 self.state_model_modes, self.design,
                                                 self._linear_gain(reaching=True))
                         else None)
                self._link_predictors[step] = found
            self._link_predictors[h] = found
        return found

    def _linear_gain(self, reaching: bool = False):
        """This law's ``K`` linearised at the set-point (:func:`flexlink.nominal.law_gain`),
        inside the boundary layer or in the reaching phase."""
        p = self.params
        return law_gain(p.lam, self.design, p.coupling_scale, p.modal_damping, p.hub_damping,
                        reaching=reaching)

    def _lag_rows(self, h: float):
        """``(g, g Ad, g Bd)`` for the step ``h`` (plain floats), from the design made
        once per law, design model and step in the process."""
        found = self._lag_gains.get(h)
        if found is None:
            found = per_step(self._lag_gains, h, self._make_lag_rows)
        return found

    def _make_lag_rows(self, h: float):
        key = self._lag_key(h)
        g = _LAG_GAINS.get(key)
        if g is None:
            g = _LAG_GAINS[key] = self.design_lag_gain(h)
        ad, bd = ZohPredictor(self.design).matrices(h)
        return tuple(g.tolist()), tuple((g @ ad).tolist()), float(g @ bd)

    def _lag_key(self, h: float) -> tuple:
        return (design_step(h), tuple(self._linear_gain().tolist()), self.design.link.params)

    def design_lag_gain(self, h: float):
        """:func:`flexlink.nominal.lag_correction`'s ``g`` (a numpy array) for this law at
        the step ``h`` (its design step), designed now (:meth:`lag_gain` keeps it for the
        process)."""
        step, gain, _ = self._lag_key(h)
        return lag_correction(step, gain, self.design).gain

    def lag_torque(self, t: float, x, previous, tau_previous: float, h: float) -> float:
        """The torque added to the law taken one step late, at sample time ``t``.

        ``x``: the state inputs as received (for ``t - h``); ``previous``: those of the
        sample before (for ``t - 2 h``); ``tau_previous``: the torque held between
        them. ``g r`` with ``r = x - (Ad previous + Bd tau_previous)``, the design
        model's one-step prediction error (:class:`ZohPredictor`), and ``g`` from
        :meth:`lag_gain`; 0 before the switch-on.
        """
        if t < self.params.t_on - _TIME_TOL:
            return 0.0
        (g0, g1, g2, g3), (a0, a1, a2, a3), b = self._lag_rows(h)
        x0, x1, x2, x3 = x
        p0, p1, p2, p3 = previous
        # g r = g x - (g Ad) previous - (g Bd) tau: plain floats on the hot path
        return (g0 * x0 + g1 * x1 + g2 * x2 + g3 * x3
                - (a0 * p0 + a1 * p1 + a2 * p2 + a3 * p3) - b * tau_previous)

    def law_state(self, x):
        """The state the law is taken at for the inputs ``x``: ``x`` itself, or the
        prediction (``predict_steps = 1`` once a step was taken)."""
        return x if self.predicted is None else self.predicted

    def output(self, t: float, x) -> ControlOutput:
        """Outputs at sample time ``t`` for the inputs ``x``: :meth:`evaluate` at
        :meth:`law_state`. Pure in the internal states."""
        return self.evaluate(t, x if self.predicted is None else self.predicted)

    def advance(self, t: float, h: float, x, out: ControlOutput | None = None) -> ControlOutput:
        """Take the outputs at ``t`` and move Phi, w (and the prediction) to ``t + h``.

        The outputs at ``t`` are held over the step (zero-order hold): Phi and w
        advance with their ``k`` and ``wdot``; with ``predict_steps = 1`` the state
        at ``t + h`` is predicted from the inputs ``x`` at ``t`` and their torque.
        ``out``, if given, must be :meth:`output` at ``(t, x)`` with the current
        states (a caller that already has it saves an evaluation). Returns the
        outputs at ``t`` (before the update).
        """
        if self.theta_start is None and t >= self.params.t_on - _TIME_TOL:
            self.theta_start = self.law_state(x)[0]
            if self.params.approach_time > 0.0:
                out = None  # the reference now starts from the latched angle
        if self.s0 is None:
            z = self.law_state(x)
            self.s0 = z[2] + self.params.lam * (z[0] - self.params.theta_d)
            out = None  # s_n changes once s0 is latched
        if out is None:
            out = self.output(t, x)
        self.phi = advance_boundary_layer(self.phi, out.k, self.params.lam, h)
        self.w = self.w + h * out.w_dot
        if self.predictor is not None:
            self.predicted = self.predictor.predict(x, out.tau, h)
        return out
