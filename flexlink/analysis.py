"""Linear, discrete-time analysis of the sampled closed loop on either master schedule.

Near the set-point the paper's loop is linear time-invariant from sample to sample,
and its stability on a master schedule is a matter of eigenvalues. Each component
is modelled as the FMU behaves between communication points, as a discrete-time
system ``s_(k+1) = A s_k + B u_k``, ``y_k = C s_k + D u_k`` (``D`` is the direct
feedthrough of the FMU's outputs on its inputs at the same point):

plant
    the link (:class:`flexlink.physics.LinkModel`, one or two modes) linearised at
    rest, which is the set-point too (the dynamics do not depend on theta and the
    stiffening is quadratic in the rate), sampled with a zero-order hold
    (:func:`flexlink.nominal.zoh`); outputs ``theta, q1, theta_dot, q1_dot``, no
    feedthrough.
observer
    the Luenberger estimator of :mod:`flexlink.fmus.observer.luenberger` on the
    one-mode nominal model (:func:`flexlink.nominal.linearise`, ZOH, its gain from
    the same placement) or the steady-state Kalman estimator of
    :mod:`flexlink.fmus.observer.kalman` on the test-bed model (``kind =
    "kalman"``: the link with ``model_modes`` modes, its gain from the same
    Riccati solution): state ``xbar_k`` (the prior), ``xbar_(k+1) = Ad xhat_k +
    Bd tau_k`` with ``xhat_k = (I - L C) xbar_k + L theta_k``. Current-estimator
    form: outputs ``xhat_k`` (feedthrough from ``theta``); prediction-estimator
    form (``prediction_estimator``): outputs ``xbar_k``, no feedthrough. (The
    estimators' start-up stage is over near the set-point.)
controller
    the sliding-mode law inside its boundary layer, where it is linear and the
    same for the CSMC and the FSMC: ``kbar = lambda Phi`` (eq. 22), so
    ``kbar sat(s / Phi) = lambda s`` whatever eta, F3 and Phi are, and
    ``tau = -(ghat_r1(x) + 2 lambda thetadot + lambda^2 (theta - theta_d)) / b1``,
    linearised at the set-point (``b1`` is even in ``q``): ``tau = K (x - x_d)``.
    ``predict_steps = 0``: ``tau_k = K u_k`` (feedthrough). ``predict_steps = 1``:
    state ``xp_k``, ``tau_k = K xp_k`` and ``xp_(k+1) = Ad u_k + Bd tau_k`` on the
    nominal model (:class:`flexlink.nominal.ZohPredictor`), no feedthrough: on a
    Jacobi master, the time-stamped controller one step late. With
    ``lag_correction`` that controller's correction too: ``tau_k = K xp_k + g
    (u_(k-1) - xp_(k-1))``, ``g`` from :func:`flexlink.nominal.lag_correction`
    (states ``xp_k, u_(k-1), xp_(k-1)``).

The components are wired as :func:`flexlink.orchestrator.system.preset` wires the
FMUs (``u = W y``), and the schedule closes the loop as
:mod:`flexlink.orchestrator.schedules` documents it:

Gauss-Seidel
    every input at ``t_k`` from the outputs at ``t_k`` (outputs in feedthrough
    order): ``y = (I - D W)^-1 C s``, ``s_(k+1) = (A + B W (I - D W)^-1 C) s_k``.
Jacobi
    the outputs read at ``t_k`` are those after the step, with the inputs of
    ``t_(k-1)`` still held: ``y_k = C s_k + D u_(k-1)``, ``u_k = W y_k``. With the
    held inputs ``v_k = u_(k-1)`` as extra state the loop is
    ``[s; v]_(k+1) = [[A + B W C, B W D], [W C, W D]] [s; v]_k``: one step of delay
    per feedthrough stage, none where no component has feedthrough (then both
    schedules are the same loop).

Phases of the law. Inside the boundary layer (``phase="boundary-layer"``, the
final approach) the law is the one above. In the reaching phase (from the
switch-on at ``t_on`` to about 2.7 s for the paper's step) the switching term is
saturated, ``kbar sat(s / Phi) = +-kbar``, and drives the angle; the linear
feedback is the equivalent control alone, ``tau = -(ghat_r1(x) + lambda
thetadot) / b1`` (``phase="reaching"``). Its rigid-body angle mode is then the
exact eigenvalue ``z = 1`` (nothing feeds the angle back linearly), which the
radius leaves out. Both phases feed ``q1`` back with about 41 kN m per unit
``q1``, and an elastic mode that the delays destabilise in either phase makes
the nonlinear run fail: a loop is usable when both radii are below 1.

Modes are reported in continuous-time terms, ``s = ln(z) / h`` (frequencies are
aliased above the Nyquist frequency ``pi / h``), with the damping ratio
``zeta = -Re(s) / |s|``:

- the *slow loop mode*: the least damped eigenvalue (largest ``|z|``) slower
  than the plant's first hub-free elastic frequency (277 rad/s for two modes,
  398 for one): the lightly damped pair near 24 rad/s that sets the final
  approach to the set-point;
- the *second elastic mode* (two-mode plant only): the least damped eigenvalue
  with a damped frequency above the geometric mean of the plant's two hub-free
  elastic frequencies (679 rad/s): the plant's 1665 rad/s mode, which the
  one-mode design model lacks and a delayed loop destabilises first.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.linalg import block_diag

from .fmus.controllers.late_states import LinkStatePredictor, link_prediction_used
from .fmus.observer.design import C_THETA, check_poles, place_current_estimator
from .fmus.observer.kalman import KalmanCore, measurement_variance, model_modes_for
from .fmus.observer.luenberger import DEFAULT_POLES
from .fmus.observer.slave import VARIABLES as _OBSERVER_VARIABLES
from .nominal import DesignModel, lag_correction, linearise, zoh
from .nominal import law_gain as nominal_law_gain
from .orchestrator.system import preset
from .physics import LinkModel, LinkParameters

__all__ = [
    "MASTERS",
    "OBSERVER_KINDS",
    "PHASES",
    "Block",
    "LoopDesign",
    "Mode",
    "LoopAnalysis",
    "law_gain",
    "plant_block",
    "observer_block",
    "controller_block",
    "closed_loop_matrix",
    "analyse",
]

#: The master schedules the analysis knows (names as in ``flexlink.orchestrator.schedules``).
#: The schedules modelled. Step-then-pass is the Gauss-Seidel loop with the FMUs' time
#: stamps (the observer waits for the measurement it gets a step early; tested bit for bit).
MASTERS = ("gauss-seidel", "jacobi", "step-then-pass")

#: The phases of the sliding-mode law (see the module notes).
PHASES = ("boundary-layer", "reaching")

#: Eigenvalues below this modulus are the exact zeros of the delay and hold states.
_ZERO = 1e-9

#: The observer FMU's parameter defaults (its one variable table).
_OBSERVER_DEFAULTS = {v.name: v.start for v in _OBSERVER_VARIABLES if v.causality == "parameter"}
#: The observer kinds the analysis models.
OBSERVER_KINDS = ("luenberger", "kalman")


def _kalman_measurement_var(observer: Mapping[str, Any]) -> float:
    """The Kalman kind's ``R`` from observer FMU parameters (defaults: the FMU's)."""
    given = {**_OBSERVER_DEFAULTS, **observer}
    return measurement_variance(float(given["measurement_noise_floor"]),
                                float(given["measurement_resolution"]),
                                float(given["measurement_noise_std"]))


@dataclass(frozen=True)
class Block:
    """One component as a discrete-time linear system between communication points.

    Attributes
    ----------
    a, b, c, d : numpy.ndarray
        ``s_(k+1) = a s_k + b u_k``, ``y_k = c s_k + d u_k``.
    inputs, outputs : tuple of str
        Names of the entries of ``u`` and ``y`` (the FMU's variable names).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


@dataclass(frozen=True)
class LoopDesign:
    """The loop and the settings that the linear analysis depends on.

    Parameters
    ----------
    step : float
        Communication step [s].
    plant_modes : {1, 2}
        Elastic modes of the plant.
    states : {"observer", "true"}
        Where the controller's states come from (as in ``preset``). On true states
        the observer runs alongside but is not in the loop.
    observer_poles : sequence of complex
        Continuous-time poles of the estimation error [rad/s] (Luenberger kind).
    prediction_estimator : bool
        The observer's output form (the FMU parameter of that name).
    predict_steps : {0, 1}
        The controllers' one-step prediction (the FMU parameter of that name).
    lag_correction : bool
        With ``predict_steps = 1``: the time-stamped controller one step late,
        with its lag correction (:func:`flexlink.nominal.lag_correction`).
    test_bed_prediction : int
        With ``predict_steps = 1``: 0, the prediction on the design model; 1 or 2, on the
        test bed with that many modes
        (:class:`~flexlink.fmus.controllers.late_states.LinkStatePredictor`, no
        correction), as the controllers with ``state_model_modes`` use it where
        :func:`~flexlink.fmus.controllers.late_states.link_prediction_used` says so.
    lam : float
        Sliding-surface slope lambda [1/s].
    coupling_scale, modal_damping, hub_damping : float
        The controllers' parameters of those names (the equivalent control's
        model terms; the paper's 1, 0, 0 by default).
    observer_kind : {"luenberger", "kalman"}
        The observer FMU's ``kind``.
    model_modes, measurement_var, process_noise
        The Kalman kind's model and noise model: its ``model_modes``, ``R`` [rad^2]
        (:func:`~flexlink.fmus.observer.kalman.measurement_variance`) and the hub and
        modal spectral densities (the FMU's defaults by default).
    """

    step: float
    plant_modes: int = 2
    states: str = "observer"
    observer_poles: tuple[complex, ...] = tuple(DEFAULT_POLES)
    prediction_estimator: bool = False
    predict_steps: int = 0
    lag_correction: bool = False
    test_bed_prediction: int = 0
    lam: float = 40.0
    coupling_scale: float = 1.0
    modal_damping: float = 0.0
    hub_damping: float = 0.0
    observer_kind: str = "luenberger"
    model_modes: int = int(_OBSERVER_DEFAULTS["model_modes"])
    measurement_var: float = _kalman_measurement_var({})
    process_noise: tuple[float, float] = (float(_OBSERVER_DEFAULTS["process_noise_hub"]),
                                          float(_OBSERVER_DEFAULTS["process_noise_modal"]))

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.step) and self.step > 0.0):
            problems.append(f"step = {self.step!r}: must be finite and > 0")
        if self.plant_modes not in (1, 2):
            problems.append(f"plant_modes = {self.plant_modes!r}: allowed: 1, 2")
        if self.states not in ("observer", "true"):
            problems.append(f"states = {self.states!r}: allowed: observer, true")
        if isinstance(self.predict_steps, bool) or self.predict_steps not in (0, 1):
            problems.append(f"predict_steps = {self.predict_steps!r}: allowed: 0, 1")
        if not (math.isfinite(self.lam) and self.lam > 0.0):
            problems.append(f"lambda = {self.lam!r}: must be finite and > 0")
        if self.observer_kind not in OBSERVER_KINDS:
            problems.append(f"observer kind = {self.observer_kind!r}: allowed: "
                            f"{', '.join(OBSERVER_KINDS)}")
        if self.test_bed_prediction not in (0, 1, 2) or (self.test_bed_prediction and (
                self.predict_steps != 1 or self.lag_correction)):
            problems.append(f"test_bed_prediction = {self.test_bed_prediction!r}: 0, or 1 "
                            "or 2 with predict_steps = 1 and no lag correction")
        if self.lag_correction and self.predict_steps != 1:
            problems.append("lag_correction = True: needs predict_steps = 1 (the controller "
                            "one step late)")
        if problems:
            raise ValueError("; ".join(problems))

    @classmethod
    def from_parameters(cls, step: float, plant_modes: int, states: str,
                        parameters: Mapping[str, Mapping[str, Any]] | None = None) -> LoopDesign:
        """The design of a loop whose FMUs get ``parameters`` on top of their defaults.

        Parameters
        ----------
        step, plant_modes, states
            As for the class.
        parameters : mapping, optional
            ``{role: {FMU parameter: value}}`` (the layout of
            :class:`flexlink.orchestrator.parameter_sets.ParameterSet`): the
            observer's ``flex_pole_re``, ``flex_pole_im``, ``rigid_pole_1``,
            ``rigid_pole_2``, ``prediction_estimator``, ``kind`` and the Kalman
            kind's ``model_modes``, ``measurement_*`` and ``process_noise_*``; the
            controller's
            ``lambda``, ``predict_steps``, ``coupling_scale``, ``modal_damping``,
            ``hub_damping`` and ``state_model_modes`` (on true states the plant's
            modes, as :func:`~flexlink.orchestrator.system.preset` sets it, on a Kalman
            observer's estimates its model's, as
            :func:`~flexlink.orchestrator.parameter_sets.bind_set` does; with
            ``predict_steps = 1`` the prediction on the link where the controllers use
            it, :func:`~flexlink.fmus.controllers.late_states.link_prediction_used`).
            Other parameters do not enter the linear loop (the approach reference and
            the feedforward are inputs to it).
        """
        parameters = parameters or {}
        observer = dict(parameters.get("observer", {}))
        controller = dict(parameters.get("controller", {}))
        default = DEFAULT_POLES
        re = float(observer.get("flex_pole_re", default[0].real))
        im = float(observer.get("flex_pole_im", default[0].imag))
        poles = (complex(re, im), complex(re, -im),
                 complex(observer.get("rigid_pole_1", default[2])),
                 complex(observer.get("rigid_pole_2", default[3])))
        kalman = {"observer_kind": str(observer.get("kind", _OBSERVER_DEFAULTS["kind"])),
                  "model_modes": int(observer.get("model_modes",
                                                  _OBSERVER_DEFAULTS["model_modes"])),
                  "measurement_var": _kalman_measurement_var(observer),
                  "process_noise": tuple(float(observer.get(name, _OBSERVER_DEFAULTS[name]))
                                         for name in ("process_noise_hub",
                                                      "process_noise_modal"))}
        law = {"lam": float(controller.get("lambda", 40.0)),
               "coupling_scale": float(controller.get("coupling_scale", 1.0)),
               "modal_damping": float(controller.get("modal_damping", 0.0)),
               "hub_damping": float(controller.get("hub_damping", 0.0))}
        predict_steps = int(controller.get("predict_steps", 0))
        # as the preset (true states: the plant's modes) and bind_set (a Kalman observer's
        # estimates: its model's modes) tell the controllers
        estimates_model = (model_modes_for(float(step), kalman["model_modes"])
                           if kalman["observer_kind"] == "kalman" else 0)
        link_modes = int(controller.get("state_model_modes",
                                        plant_modes if states == "true" else estimates_model))
        gain_of = (law["lam"], None, law["coupling_scale"], law["modal_damping"],
                   law["hub_damping"])
        on_link = bool(predict_steps == 1 and link_modes and link_prediction_used(
            float(step), nominal_law_gain(*gain_of), link_modes, None,
            nominal_law_gain(*gain_of, reaching=True)))
        return cls(step=float(step), plant_modes=int(plant_modes), states=states,
                   observer_poles=poles, **kalman,
                   prediction_estimator=bool(observer.get("prediction_estimator", False)),
                   predict_steps=predict_steps, **law,
                   test_bed_prediction=link_modes if on_link else 0)


@dataclass(frozen=True)
class Mode:
    """One closed-loop eigenvalue, also in continuous-time terms.

    Attributes
    ----------
    z : complex
        Eigenvalue per sample.
    s : complex
        ``ln(z) / h`` [rad/s] (imaginary part >= 0 of the pair).
    """

    z: complex
    s: complex

    @property
    def frequency(self) -> float:
        """``|s|`` [rad/s]."""
        return abs(self.s)

    @property
    def damping(self) -> float:
        """Damping ratio ``-Re(s) / |s|`` (negative: the mode grows)."""
        return -self.s.real / abs(self.s)


@dataclass(frozen=True)
class LoopAnalysis:
    """What :func:`analyse` found for one loop on one master.

    Attributes
    ----------
    master : str
    design : LoopDesign
    phase : str
        ``boundary-layer`` or ``reaching``.
    eigenvalues : numpy.ndarray
        Every eigenvalue of the closed-loop matrix per sample (in the reaching
        phase without the rigid-body ``z = 1``).
    slow_mode : Mode
        See the module notes.
    second_elastic_mode : Mode or None
        ``None`` on the one-mode plant.
    """

    master: str
    design: LoopDesign
    phase: str
    eigenvalues: np.ndarray
    slow_mode: Mode
    second_elastic_mode: Mode | None

    @property
    def spectral_radius(self) -> float:
        """``max |z|``: below 1 the loop is stable in its phase."""
        return float(np.abs(self.eigenvalues).max())

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def law_gain(lam: float = 40.0, phase: str = "boundary-layer",
             design: DesignModel | None = None, coupling_scale: float = 1.0,
             modal_damping: float = 0.0, hub_damping: float = 0.0) -> np.ndarray:
    """``K`` of the sliding-mode law linearised at the set-point, in one of its phases.

    ``tau = K [theta - theta_d, q1, theta_dot, q1_dot]`` with ``K = -(A_3 +
    [lambda^2, 0, 2 lambda, 0]) / b1(0)`` inside the boundary layer and ``K = -(A_3 +
    [0, 0, lambda, 0]) / b1(0)`` in the reaching phase (the equivalent control alone),
    ``A_3`` the hub-acceleration row of :func:`flexlink.nominal.linearise`, scaled by
    ``coupling_scale``, with ``modal_damping`` added on ``q1_dot`` and ``hub_damping``
    on ``theta_dot`` (the controllers' parameters of those names;
    :func:`flexlink.nominal.law_gain`, the one definition).
    """
    if phase not in PHASES:
        raise ValueError(f"phase = {phase!r}: allowed: {', '.join(PHASES)}")
    return nominal_law_gain(lam, design, coupling_scale, modal_damping, hub_damping,
                            reaching=phase == "reaching")


@lru_cache(maxsize=4)
def _link(plant_modes: int) -> LinkModel:
    return LinkModel(LinkParameters(n_modes=plant_modes))


@lru_cache(maxsize=1)
def _design_linearised() -> tuple[np.ndarray, np.ndarray]:
    return linearise()


@lru_cache(maxsize=16)
def _design_zoh(h: float) -> tuple[np.ndarray, np.ndarray]:
    ad, bd = zoh(*_design_linearised(), h)
    ad.flags.writeable = bd.flags.writeable = False  # shared by every caller (cached)
    return ad, bd


@lru_cache(maxsize=64)
def plant_block(plant_modes: int, h: float, youngs_modulus: float | None = None,
                payload_mass: float | None = None) -> Block:
    """The link linearised at rest, ZOH at ``h``; outputs ``theta, q1, theta_dot, q1_dot``.

    ``youngs_modulus`` [Pa], ``payload_mass`` [kg]: the plant's, if not the nominal.
    """
    changes = {k: v for k, v in (("youngs_modulus", youngs_modulus),
                                  ("payload_mass", payload_mass)) if v is not None}
    link = LinkModel(LinkParameters(n_modes=plant_modes, **changes)) if changes \
        else _link(plant_modes)
    a, b = link.linear_system()
    ad, bd = zoh(a, b, h)
    block = Block(ad, bd[:, None], link.design_states(), np.zeros((4, 1)), ("tau",),
                  ("theta", "q1", "theta_dot", "q1_dot"))
    for matrix in (block.a, block.b, block.c, block.d):
        matrix.flags.writeable = False  # shared by every caller (cached)
    return block


def observer_block(h: float, poles: Sequence[complex] = DEFAULT_POLES,
                   prediction_estimator: bool = False, kind: str = "luenberger",
                   model_modes: int = 0, measurement_var: float | None = None,
                   process_noise: tuple[float, float] | None = None) -> Block:
    """The observer at step ``h``; inputs ``theta, tau``, outputs the estimates.

    ``kind = "luenberger"``: ``poles`` on the one-mode nominal model; ``"kalman"``:
    :class:`~flexlink.fmus.observer.kalman.KalmanCore`'s steady-state gain on the link
    with ``model_modes`` modes (0: as many as ``h`` resolves,
    :func:`~flexlink.fmus.observer.kalman.model_modes_for`), ``measurement_var`` and
    ``process_noise`` (the FMU's defaults if ``None``); its published estimates are the
    model's first four states.
    """
    if kind == "kalman":
        core = KalmanCore(model_modes_for(h, model_modes),
                          _kalman_measurement_var({}) if measurement_var is None
                          else measurement_var,
                          LoopDesign.process_noise if process_noise is None else process_noise)
        ad, bd, _, gain = core.matrices(h)
        c_theta, published = core.c, list(core.index)
    else:
        ad, bd = _design_zoh(h)
        gain = place_current_estimator(ad, check_poles(poles, "observer poles"), h)
        c_theta, published = C_THETA, [0, 1, 2, 3]
    size = len(gain)
    correct = np.eye(size) - np.outer(gain, c_theta)
    a = ad @ correct
    b = np.column_stack([ad @ gain, bd])
    if prediction_estimator:
        c, d = np.eye(size)[published], np.zeros((4, 2))
    else:
        c, d = correct[published], np.column_stack([gain[published], np.zeros(4)])
    return Block(a, b, c, d, ("theta", "tau"),
                 ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat"))


def controller_block(h: float, lam: float = 40.0, predict_steps: int = 0,
                     phase: str = "boundary-layer", coupling_scale: float = 1.0,
                     modal_damping: float = 0.0, hub_damping: float = 0.0,
                     lag_correction: bool = False, test_bed_prediction: int = 0) -> Block:
    """The law in ``phase``; inputs the four states, output ``tau``. ``lag_correction``
    (with ``predict_steps = 1``): with the correction, its gain designed on the law
    inside the boundary layer whatever the phase (as the controllers do).
    ``test_bed_prediction`` (1 or 2, with ``predict_steps = 1``): the prediction on the
    test bed with that many modes, state the predictor's prior ``z_k``: ``tau_k = K C
    z_k``, ``z_(k+1) = Ad (z_k + M (u_k - C z_k)) + Bd tau_k``."""
    gain = law_gain(lam, phase, None, coupling_scale, modal_damping, hub_damping)[None, :]
    inputs, outputs = ("theta", "q1", "theta_dot", "q1_dot"), ("tau",)
    if predict_steps == 0:
        return Block(np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((1, 0)), gain, inputs,
                     outputs)
    if test_bed_prediction:
        predictor = LinkStatePredictor(test_bed_prediction, h)
        ad, bd, pick, m = predictor.ad, predictor.bd, predictor.c, predictor.gain
        law = gain @ pick
        a = ad @ (np.eye(len(ad)) - m @ pick) + np.outer(bd, law[0])
        return Block(a, ad @ m, law, np.zeros((1, 4)), inputs, outputs)
    ad, bd = _design_zoh(h)
    if not lag_correction:
        return Block(np.outer(bd, gain), ad, gain, np.zeros((1, 4)), inputs, outputs)
    g = _lag_gain(h, lam, coupling_scale, modal_damping, hub_damping)
    eye, zero = np.eye(4), np.zeros((4, 4))
    c = np.concatenate([gain[0], g, -g])[None, :]  # K xp_k + g (u_(k-1) - xp_(k-1))
    a = np.block([[zero, zero, zero], [zero, zero, zero], [eye, zero, zero]])
    a[:4] += np.outer(bd, c[0])
    b = np.vstack([ad, eye, zero])
    return Block(a, b, c, np.zeros((1, 4)), inputs, outputs)


@lru_cache(maxsize=16)
def _lag_gain(h: float, lam: float, coupling_scale: float, modal_damping: float,
              hub_damping: float) -> np.ndarray:
    gain = nominal_law_gain(lam, None, coupling_scale, modal_damping, hub_damping)
    g = lag_correction(h, gain).gain
    g.flags.writeable = False  # shared by every caller (cached)
    return g


def _wiring(design: LoopDesign, phase: str, plant: Mapping[str, float] | None = None):
    spec = preset("csmc", design.states, design.plant_modes, step=design.step,
                  stop=max(design.step, 1.0))
    plant = plant or {}
    blocks = {
        "plant": plant_block(design.plant_modes, design.step, plant.get("youngs_modulus"),
                             plant.get("payload_mass")),
        "observer": observer_block(design.step, design.observer_poles,
                                   design.prediction_estimator, design.observer_kind,
                                   design.model_modes, design.measurement_var,
                                   design.process_noise),
        "controller": controller_block(design.step, design.lam, design.predict_steps, phase,
                                       design.coupling_scale, design.modal_damping,
                                       design.hub_damping, design.lag_correction,
                                       design.test_bed_prediction),
    }
    return blocks, spec.connections


def closed_loop_matrix(design: LoopDesign, master: str,
                       phase: str = "boundary-layer",
                       plant: Mapping[str, float] | None = None) -> np.ndarray:
    """The closed loop's state matrix per sample on ``master`` (see the module notes);
    ``plant``: ``youngs_modulus`` and/or ``payload_mass`` of the plant, if not the
    nominal ones (the controller and observer keep their design model)."""
    if master not in MASTERS:
        raise ValueError(f"master = {master!r}: allowed: {', '.join(MASTERS)}")
    blocks, connections = _wiring(design, phase, plant)
    names = list(blocks)
    y_at, u_at, ny, nu = {}, {}, 0, 0
    for name in names:
        for var in blocks[name].outputs:
            y_at[f"{name}.{var}"] = ny
            ny += 1
        for var in blocks[name].inputs:
            u_at[f"{name}.{var}"] = nu
            nu += 1
    w = np.zeros((nu, ny))
    for conn in connections:
        # the time stamps (plant.sample_time, ...) are no signal of the linear loop
        if conn.target in u_at and conn.source in y_at:
            w[u_at[conn.target], y_at[conn.source]] = 1.0
    a = block_diag(*[blocks[n].a for n in names])
    b = block_diag(*[blocks[n].b for n in names])
    c = block_diag(*[blocks[n].c for n in names])
    d = block_diag(*[blocks[n].d for n in names])
    if master in ("gauss-seidel", "step-then-pass"):
        outputs = np.linalg.solve(np.eye(ny) - d @ w, c)  # acyclic feedthrough: D W nilpotent
        return a + b @ w @ outputs
    return np.block([[a + b @ w @ c, b @ w @ d], [w @ c, w @ d]])


def _mode(z: complex, h: float) -> Mode:
    s = cmath.log(z) / h
    return Mode(complex(z), complex(s.real, abs(s.imag)))


def analyse(design: LoopDesign, master: str, phase: str = "boundary-layer",
            plant: Mapping[str, float] | None = None) -> LoopAnalysis:
    """Eigenvalues, spectral radius and the two modes of interest of one loop.

    Parameters
    ----------
    design : LoopDesign
        The loop (see :meth:`LoopDesign.from_parameters` for FMU parameters).
    master : {"gauss-seidel", "jacobi"}
        The schedule.
    phase : {"boundary-layer", "reaching"}
        The phase of the law (see the module notes).
    plant : mapping, optional
        ``youngs_modulus`` [Pa] and/or ``payload_mass`` [kg] of the plant when not
        the nominal link (see :func:`closed_loop_matrix`).

    Returns
    -------
    LoopAnalysis

    Examples
    --------
    >>> unbound = analyse(LoopDesign(1e-3, plant_modes=2, states="true"), "jacobi")
    >>> unbound.stable, round(unbound.second_elastic_mode.damping, 3)
    (False, -0.081)
    """
    z = np.linalg.eigvals(closed_loop_matrix(design, master, phase, plant))
    if phase == "reaching":  # the rigid-body angle: exactly 1 up to rounding
        z = np.delete(z, int(np.argmin(np.abs(z - 1.0))))
    h = design.step
    candidates = [complex(v) for v in z if abs(v) > _ZERO]
    hub_free = _link(design.plant_modes).free_hub_frequencies()
    slow = [v for v in candidates if abs(cmath.log(v)) / h < hub_free[0]]
    slow_mode = _mode(max(slow, key=abs), h)
    second = None
    if design.plant_modes == 2:
        split = math.sqrt(hub_free[0] * hub_free[1])
        fast = [v for v in candidates if abs(cmath.log(v).imag) / h > split]
        if fast:
            second = _mode(max(fast, key=abs), h)
    return LoopAnalysis(master, design, phase, z, slow_mode, second)
