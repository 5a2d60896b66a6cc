"""The design model of the controllers and the observer (Chalhoub et al. 2006).

Controllers and observer are designed on the one-mode model ``x_r = [theta, q21,
thetadot, q21dot]`` (eq. 8). The torque gains ``b1`` and ``b2`` are taken as fully
known: they are computed here from the physics core (:class:`LinkModel` with one
mode), never retyped from Appendix A. The drift terms are the paper's *nominal*
functions ``ghat_r1`` (eq. 10) and ``ghat_r2`` (eq. 28), deliberately perturbed
versions of the exact ones; they are used as printed (eq. 10's ``-70 x3`` term
included, see model-facts.md).

The design model is also used linearised at rest and sampled with a zero-order
hold (:func:`linearise`, :func:`zoh`, :class:`ZohPredictor`): the observer designs
its gain on it, the controllers predict one step ahead on it, and the linear loop
analysis (:mod:`flexlink.analysis`) models both with it.

A controller that sees its state inputs one step late (a Jacobi master) predicts
them on this model; what the model leaves out (the test bed's second elastic
mode) it corrects from the model's own one-step prediction error
(:func:`lag_correction`), with a gain designed on the test-bed model.

This module is the one definition of those functions for the FMUs, the reference
runner, the analysis and the tests.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .fmus.matrix_exponential import expm
from .fmus.step_size import per_step
from .physics import LinkModel, LinkParameters

__all__ = ["DesignModel", "g_hat_r1", "g_hat_r2", "linearise", "zoh", "ZohPredictor",
           "law_gain", "LagCorrection", "lag_correction"]

#: Step of the complex-step derivative (no subtractive cancellation at any size).
_CSTEP = 1e-30


def g_hat_r1(theta: float, q: float, theta_dot: float, q_dot: float) -> float:
    """Nominal hub-acceleration drift, eq. 10 [rad/s^2]."""
    return -q * (700.0 * theta_dot * q_dot - 70.0 * theta_dot - 770_000.0) / (300.0 * q * q + 6.0)


def g_hat_r2(theta: float, q: float, theta_dot: float, q_dot: float) -> float:
    """Nominal modal-acceleration drift, eq. 28 [m/s^2]."""
    return -q * (
        650_000.0 * q * q + 60.0 * q * theta_dot**2 - 780.0 * q_dot + 80.0 * theta_dot + 930_000.0
    ) / (300.0 * q * q + 6.0)


class DesignModel:
    """The one-mode design model: exact ``b1``, ``b2`` and the nominal drifts.

    Parameters
    ----------
    params : LinkParameters, optional
        Physical parameters; ``n_modes`` is forced to 1. The paper's by default.

    Notes
    -----
    With one mode ``M(q) = [[J0 + m q^2, c], [c, m]]``, so
    ``b = M(q)^-1 e1 = [m, -c] / (m^2 q^2 + m J0 - c^2)``; the constants come from
    :class:`~flexlink.physics.LinkModel` and the closed form is checked against
    :meth:`~flexlink.physics.LinkModel.input_gain` in the tests.
    """

    def __init__(self, params: LinkParameters | None = None) -> None:
        params = (params or LinkParameters()).replace(n_modes=1)
        self.link = LinkModel(params)
        self._m = float(self.link.modal_mass[0, 0])
        self._c = float(self.link.coupling[0])
        self._d0 = self._m * self.link.hub_inertia - self._c * self._c

    def b1(self, q: float) -> float:
        """Torque gain of the hub acceleration, ``b1(q)`` [rad/(s^2 N m)]."""
        return self._m / (self._m * self._m * q * q + self._d0)

    def b2(self, q: float) -> float:
        """Torque gain of the modal acceleration, ``b2(q)`` [m/(s^2 N m)]."""
        return -self._c / (self._m * self._m * q * q + self._d0)

    g_hat_r1 = staticmethod(g_hat_r1)
    g_hat_r2 = staticmethod(g_hat_r2)


def linearise(design: DesignModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the nominal one-mode model linearised at ``x = 0, tau = 0``.

    State ``[theta, q1, theta_dot, q1_dot]`` (q1: the paper's q21);
    ``B = [0, 0, b1(0), b2(0)]``. The drift rows are the complex-step derivative of
    ``ghat_r1`` and ``ghat_r2`` (``Im f(x + i h e_j) / h`` with ``h = 1e-30``: exact
    to rounding). The torque term does not contribute to ``A`` at ``tau = 0``.
    Neither drift depends on ``theta``, so the model is the same at any hub angle
    (the set-point included).

    Parameters
    ----------
    design : DesignModel, optional
        The paper's by default.
    """
    design = design or DesignModel()
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for j in range(4):
        x = [0.0, 0.0, 0.0, 0.0]
        x[j] = complex(0.0, _CSTEP)
        a[2, j] = design.g_hat_r1(*x).imag / _CSTEP
        a[3, j] = design.g_hat_r2(*x).imag / _CSTEP
    b = np.array([0.0, 0.0, design.b1(0.0), design.b2(0.0)])
    return a, b


def zoh(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(Ad, Bd)`` of ``x' = a x + b u`` at step ``h``.

    ``Ad = exp(a h)`` and ``Bd = int_0^h exp(a s) ds b``, both from one matrix
    exponential of the augmented matrix ``[[a h, b h], [0, 0]]``.
    """
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n] = a * h
    big[:n, n] = b * h
    e = expm(big)
    return e[:n, :n], e[:n, n].copy()


class ZohPredictor:
    """One-step prediction on the linearised design model, torque held (zero-order hold).

    ``x_(k+1) = Ad x_k + Bd tau_k`` with ``(Ad, Bd) = zoh(*linearise(design), h)``,
    computed once per step size met.

    Parameters
    ----------
    design : DesignModel, optional
        The paper's by default.
    """

    def __init__(self, design: DesignModel | None = None) -> None:
        self.a, self.b = linearise(design)
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._rows: dict[float, tuple] = {}

    def matrices(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Ad, Bd)`` for the step ``h``."""
        found = self._cache.get(h)
        if found is None:
            found = per_step(self._cache, h, lambda step: zoh(self.a, self.b, step))
        return found

    def _make_rows(self, h: float) -> tuple[tuple[float, ...], ...]:
        ad, bd = self.matrices(h)
        return tuple((*ad[i].tolist(), float(bd[i])) for i in range(4))

    def predict(self, x, tau: float, h: float) -> tuple[float, float, float, float]:
        """The state ``h`` after ``x = (theta, q1, theta_dot, q1_dot)`` with ``tau`` held."""
        rows = self._rows.get(h)
        if rows is None:
            rows = per_step(self._rows, h, self._make_rows)
        # Plain floats: for four states this is several times faster than numpy.
        x0, x1, x2, x3 = x
        (a00, a01, a02, a03, b0), (a10, a11, a12, a13, b1), \
            (a20, a21, a22, a23, b2), (a30, a31, a32, a33, b3) = rows
        return (a00 * x0 + a01 * x1 + a02 * x2 + a03 * x3 + b0 * tau,
                a10 * x0 + a11 * x1 + a12 * x2 + a13 * x3 + b1 * tau,
                a20 * x0 + a21 * x1 + a22 * x2 + a23 * x3 + b2 * tau,
                a30 * x0 + a31 * x1 + a32 * x2 + a33 * x3 + b3 * tau)


def law_gain(lam: float = 40.0, design: DesignModel | None = None, coupling_scale: float = 1.0,
             modal_damping: float = 0.0, hub_damping: float = 0.0,
             reaching: bool = False) -> np.ndarray:
    """``K`` of the sliding-mode law linearised at the set-point.

    ``tau = K [theta - theta_d, q1, theta_dot, q1_dot]`` with ``K = -(A_3 +
    [lambda^2, 0, 2 lambda, 0]) / b1(0)`` inside the boundary layer and, with
    ``reaching``, ``K = -(A_3 + [0, 0, lambda, 0]) / b1(0)`` (the equivalent control
    alone); ``A_3`` is the hub-acceleration row of :func:`linearise`, scaled by
    ``coupling_scale``, with ``modal_damping`` added on ``q1_dot`` and ``hub_damping``
    on ``theta_dot`` (the controllers' parameters of those names).
    """
    design = design or DesignModel()
    a, _ = linearise(design)
    surface = [0.0, 0.0, lam, 0.0] if reaching else [lam * lam, 0.0, 2.0 * lam, 0.0]
    model = coupling_scale * a[2] + np.array([0.0, 0.0, hub_damping, modal_damping])
    return -(model + np.array(surface)) / design.b1(0.0)


#: Scale of the correction gain's entries (per unit theta, q1, theta_dot, q1_dot
#: residual) in the design's iteration: the entries found are of these orders.
_GAIN_SCALE = np.array([1e5, 1e5, 1e2, 1e2])
#: The design's iterations and the relative mismatch of the slow mode it accepts.
_DESIGN_ITERATIONS = 30
_DESIGN_TOLERANCE = 1e-9


class LagCorrection(NamedTuple):
    """The lag correction designed for one step (see :func:`lag_correction`).

    Attributes
    ----------
    gain : numpy.ndarray
        ``g`` [N m per unit residual of theta, q1, theta_dot, q1_dot]; zero when the
        design did not converge.
    on_time, late, corrected : complex
        The slow loop mode [rad/s] of the design loop with the controller on time,
        one step late on the model's prediction alone, and one step late with the
        correction.
    converged : bool
        Whether ``corrected`` matches ``on_time`` (relative mismatch below 1e-9).
    radius : float
        Spectral radius of the corrected late loop (of the uncorrected one when the
        correction is rejected).
    used : bool
        Whether the correction is used: converged, and the corrected late loop
        stable (radius below 1). Otherwise ``gain`` is zero (the law one step late
        as without it): for the paper's law at 1.5 and 2 ms the match of the slow
        mode destabilises the (aliased) second mode; for the robust design's laws
        (:mod:`flexlink.designs`) it does too, so their runs are unchanged.
    """

    gain: np.ndarray
    on_time: complex
    late: complex
    corrected: complex
    converged: bool
    radius: float
    used: bool


def _slow_mode(matrix: np.ndarray, h: float, below: float) -> complex:
    """The least damped eigenvalue slower than ``below`` [rad/s], as ``ln(z) / h``."""
    z = np.linalg.eigvals(matrix)
    z = z[np.abs(z) > 1e-9]
    s = np.log(z.astype(complex)) / h
    slow = s[np.abs(s) < below]
    best = slow[np.argmax(slow.real)]
    return complex(best.real, abs(best.imag))


def _late_loop(plant_a: np.ndarray, plant_b: np.ndarray, out: np.ndarray, gain: np.ndarray,
               ad: np.ndarray, bd: np.ndarray, g: np.ndarray) -> np.ndarray:
    """The loop with the controller one step late: ``tau_k = K (Ad u_(k-1) + Bd tau_(k-1))
    + g (u_(k-1) - Ad u_(k-2) - Bd tau_(k-2))``, ``u_k = out p_k``. State ``[p, u_(k-1),
    u_(k-2), tau_(k-1), tau_(k-2)]``."""
    n = plant_a.shape[0]
    size = n + 10
    law = np.zeros(size)  # tau_k as a row on the state
    law[n:n + 4] = gain @ ad + g
    law[n + 4:n + 8] = -g @ ad
    law[n + 8] = gain @ bd
    law[n + 9] = -g @ bd
    loop = np.zeros((size, size))
    loop[:n] = np.outer(plant_b, law)
    loop[:n, :n] += plant_a
    loop[n:n + 4, :n] = out
    loop[n + 4:n + 8, n:n + 4] = np.eye(4)
    loop[n + 8] = law
    loop[n + 9, n + 8] = 1.0
    return loop


def loop_radius(loop: np.ndarray, reaching: bool = False) -> float:
    """Spectral radius of a loop matrix per sample; ``reaching``: of a loop on the law's
    reaching phase, whose rigid-body angle mode is exactly 1 (the equivalent control has
    no angle term) and is left out, as :func:`flexlink.analysis.analyse` leaves it out."""
    z = np.linalg.eigvals(loop)
    if reaching:
        z = np.delete(z, int(np.argmin(np.abs(z - 1.0))))
    return float(np.abs(z).max())


def late_radius(h: float, gain: np.ndarray, correction: np.ndarray,
                design: DesignModel | None = None, plant: LinkParameters | None = None,
                reaching: bool = False) -> float:
    """Spectral radius of the loop on ``plant`` (the test bed, two modes, by default) with
    the law ``gain`` one step late on the design model's prediction and the lag
    correction ``correction`` (its ``g``: :func:`lag_correction`'s, designed on the law
    inside the boundary layer, which the controllers add in both phases); ``reaching``:
    ``gain`` is the reaching phase's (see :func:`loop_radius`)."""
    link = LinkModel(plant or LinkParameters(n_modes=2))
    plant_a, plant_b = zoh(*link.linear_system(), h)
    ad, bd = zoh(*linearise(design), h)
    loop = _late_loop(plant_a, plant_b, link.design_states(), np.asarray(gain, dtype=float),
                      ad, bd, np.asarray(correction, dtype=float))
    return loop_radius(loop, reaching)


def lag_correction(h: float, gain: np.ndarray, design: DesignModel | None = None,
                   plant: LinkParameters | None = None) -> LagCorrection:
    """The gain ``g`` of the correction a one-step-late controller adds to its torque.

    A controller whose state inputs ``u`` arrive one step late takes the law at
    ``Ad u_(k-1) + Bd tau_(k-1)`` (:class:`ZohPredictor`). On the test bed that
    prediction misses the second elastic mode, and the loop's slow mode (the
    final approach to the set-point) is less damped than with the inputs on time.
    The correction adds ``g r`` to the torque, ``r = u_(k-1) - (Ad u_(k-2) + Bd
    tau_(k-2))`` the design model's own one-step prediction error: zero for
    inputs the model explains (a one-mode link, to its 2-3 % perturbation), so
    the correction acts on what the model leaves out.

    ``g`` (when used, see :class:`LagCorrection`) makes the slow mode of the
    linear loop on ``plant`` (the test bed, two modes, by default) with the
    controller one step late equal to that with the controller on time (true
    states, law ``tau = gain u``, the boundary layer; the loop of
    :mod:`flexlink.analysis`): two real conditions on four entries,
    the least-norm solution (in the scale of ``_GAIN_SCALE``) by Gauss-Newton
    from ``g = 0``.

    Parameters
    ----------
    h : float
        Communication step [s].
    gain : numpy.ndarray
        The law's ``K`` (:func:`law_gain`).
    design : DesignModel, optional
        The prediction's model (the paper's by default).
    plant : LinkParameters, optional
        The test bed the correction is designed on (the paper's link, two modes,
        by default).

    Returns
    -------
    LagCorrection
    """
    link = LinkModel(plant or LinkParameters(n_modes=2))
    a, b = link.linear_system()
    plant_a, plant_b = zoh(a, b, h)
    out = link.design_states()
    ad, bd = zoh(*linearise(design), h)
    gain = np.asarray(gain, dtype=float)
    below = float(link.free_hub_frequencies()[0])
    on_time = _slow_mode(plant_a + np.outer(plant_b, gain @ out), h, below)

    def mismatch(x: np.ndarray) -> np.ndarray:
        mode = _slow_mode(_late_loop(plant_a, plant_b, out, gain, ad, bd, x * _GAIN_SCALE),
                          h, below)
        return np.array([mode.real - on_time.real, mode.imag - on_time.imag])

    x = np.zeros(4)
    late = complex(*(mismatch(x) + [on_time.real, on_time.imag]))
    converged = False
    for _ in range(_DESIGN_ITERATIONS):
        f = mismatch(x)
        if np.hypot(*f) <= _DESIGN_TOLERANCE * abs(on_time):
            converged = True
            break
        jac = np.column_stack([(mismatch(x + 1e-6 * e) - f) / 1e-6 for e in np.eye(4)])
        x = x - np.linalg.lstsq(jac, f, rcond=None)[0]
        if not np.all(np.isfinite(x)):
            break
    f = mismatch(x) if np.all(np.isfinite(x)) else np.array([np.inf, np.inf])
    converged = converged or bool(np.hypot(*f) <= _DESIGN_TOLERANCE * abs(on_time))
    g = x * _GAIN_SCALE if converged else np.zeros(4)
    corrected = complex(*(mismatch(g / _GAIN_SCALE) + [on_time.real, on_time.imag]))
    radius = float(np.abs(np.linalg.eigvals(
        _late_loop(plant_a, plant_b, out, gain, ad, bd, g))).max())
    used = converged and radius < 1.0
    if not used:
        g = np.zeros(4)
        radius = float(np.abs(np.linalg.eigvals(
            _late_loop(plant_a, plant_b, out, gain, ad, bd, g))).max())
    return LagCorrection(g, on_time, late, corrected, converged, radius, used)
