"""The paper's controllers (section 3), written again from the equations without flexlink.

- eq. 10: ``ghat_r1 = -x2 (700 x3 x4 - 70 x3 - 770000) / (300 x2^2 + 6)`` (as printed);
- eq. 12-13: ``e1 = theta - theta_d``, ``s = e1' + lambda e1``;
- eq. 14: ``tau_eq = b1^-1 (-ghat_r1 + x1d'' - lambda e1')`` with ``x1d'' = 0``;
- eq. 18, 21-22: ``k = eta + F3``, ``tau = tau_eq - b1^-1 kbar sat(s / Phi)``,
  ``kbar = k - Phi'``, ``Phi' + lambda Phi = k``;
- eq. 23-27 (V2, behind a switch): inside the activation window ``w'`` from eq. 27 and
  ``kbar`` from eq. 25, both taken as equalities, ``w`` integrated by Euler;
- the eta-FIS (Table 1) and alpha-FIS (Table 2): Mamdani, min clipping, max aggregation,
  centroid; here integrated exactly over the breakpoints of the aggregate (Simpson's rule
  per linear piece, exact for ``x mu(x)``), where the project uses a closed form.

``b1`` is ``[M(q)^-1]_11`` of the one-mode model of :mod:`tests.independent.link`.

Readings the paper leaves open, taken as the project documents them (README, "The
controllers"): sampled at the communication step with the states held (Phi advanced
exactly over the step with ``k`` of the sample), ``Phi(0) = k(theta_d) / lambda``, the
torque 0 before ``t_on``, ``k`` in eq. 22 evaluated at the current state (the paper writes
``k(theta_d)``), ``s0`` latched at the first step, the activation window of V2 read as
``(s0 - s)/s0`` (reading 1) or ``s/s0`` (reading 2) in [2 %, 33 %].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .link import Link

_ONE_MODE = Link(n_modes=1)

#: Documented defaults of the fuzzy systems (README, "The controllers").
ETA_CENTRES = (-0.98, -0.78, 0.018, 0.845, 0.997)
ETA_SMALL = (0.27, 0.27, 3.06)
ETA_LARGE = (40.59, 42.705, 42.705)
ALPHA_CENTRES = (-1.0, -0.5, 0.0, 0.5, 1.0)
ALPHA_ZERO = (-2.0, 0.0, 2.0)
ALPHA_LARGE = (-50.0, -50.0, -20.0)


def g_hat_r1(x2: float, x3: float, x4: float) -> float:
    """Eq. 10 as printed."""
    return -x2 * (700.0 * x3 * x4 - 70.0 * x3 - 770000.0) / (300.0 * x2**2 + 6.0)


def b1(q: float) -> float:
    """``[M(q)^-1]_11`` of the one-mode model: ``m / (m^2 q^2 + m J0 - c^2)`` by Cramer."""
    cst = _ONE_MODE.constants
    m, c, j0 = float(cst["Mq"][0, 0]), float(cst["c"][0]), float(cst["J0"])
    return m / ((j0 + m * q * q) * m - c * c)


def _triangle(tri, x: float) -> float:
    a, b, c = tri
    if x < a or x > c:
        return 0.0
    if x <= b:
        return 1.0 if b == a else (x - a) / (b - a)
    return 1.0 if c == b else (c - x) / (c - b)


def _grades(x: float, centres) -> list[float]:
    """NLarge, NSmall, Zero, PSmall, PLarge: shoulders at both ends, triangles between."""
    c = centres
    out = []
    for i in range(5):
        if i == 0:
            out.append(1.0 if x <= c[0] else max(0.0, min(1.0, (c[1] - x) / (c[1] - c[0]))))
        elif i == 4:
            out.append(1.0 if x >= c[4] else max(0.0, min(1.0, (x - c[3]) / (c[4] - c[3]))))
        else:
            out.append(_triangle((c[i - 1], c[i], c[i + 1]), x))
    return out


def mamdani(x: float, centres, sets, rules) -> float:
    """Centroid of ``max_r min(grade_r(x), mu_{rule r}(y))`` by exact piecewise integration."""
    grades = _grades(x, centres)
    levels = [0.0, 0.0]
    for grade, out in zip(grades, rules, strict=True):
        levels[out] = max(levels[out], grade)

    def mu(y: float) -> float:
        return max(min(levels[i], _triangle(sets[i], y)) for i in (0, 1))

    points = set()
    for (a, b, c), level in zip(sets, levels, strict=True):
        points |= {a, b, c}
        if 0.0 < level < 1.0:
            points |= {a + level * (b - a), c - level * (c - b)}
    points = sorted(points)
    area = moment = 0.0
    for lo, hi in zip(points[:-1], points[1:], strict=True):
        mid = 0.5 * (lo + hi)
        f0, f1, f2 = mu(lo), mu(mid), mu(hi)
        area += (hi - lo) / 6.0 * (f0 + 4.0 * f1 + f2)
        moment += (hi - lo) / 6.0 * (lo * f0 + 4.0 * mid * f1 + hi * f2)
    return moment / area


def eta_fis(e_n: float, centres=ETA_CENTRES, small=ETA_SMALL, large=ETA_LARGE) -> float:
    """Table 1: NLarge, Zero, PLarge -> small; NSmall, PSmall -> large."""
    return mamdani(e_n, centres, (small, large), (0, 1, 0, 1, 0))


def alpha_fis(s_n: float, centres=ALPHA_CENTRES, zero=ALPHA_ZERO, large=ALPHA_LARGE) -> float:
    """Table 2: NLarge, Zero, PLarge -> zero; NSmall, PSmall -> large (negative)."""
    return mamdani(s_n, centres, (large, zero), (1, 0, 1, 0, 1))


def sat(v: float) -> float:
    return max(-1.0, min(1.0, v))


@dataclass
class PaperController:
    """CSMC (``fuzzy=False``) or FSMC, sample by sample.

    ``eta_args`` and ``alpha_args`` are ``(centres, lower set, upper set)`` of the two
    fuzzy systems (the eta-FIS: small, large; the alpha-FIS: large, zero).
    """

    theta_d: float = math.pi / 2
    lam: float = 40.0
    F3: float = 12.5
    eta: float = 11.0
    t_on: float = 0.02
    fuzzy: bool = False
    eta_args: tuple = (ETA_CENTRES, ETA_SMALL, ETA_LARGE)
    alpha_args: tuple = (ALPHA_CENTRES, ALPHA_ZERO, ALPHA_LARGE)
    v2: bool = False
    v2_window: int = 1
    #: The robust design's terms (flexlink.designs), 0 / 1 for the paper's law.
    coupling_scale: float = 1.0
    modal_damping: float = 0.0
    hub_damping: float = 0.0
    rigid_feedforward: float = 0.0
    approach_time: float = 0.0
    start: float | None = None
    phi: float = field(init=False)
    w: float = 0.0
    s0: float | None = None

    def __post_init__(self) -> None:
        self.phi = self.k(self.theta_d) / self.lam

    def eta_at(self, theta: float) -> float:
        if not self.fuzzy:
            return self.eta
        return eta_fis((self.theta_d - theta) / self.theta_d, *self.eta_args)

    def k(self, theta: float) -> float:
        return self.eta_at(theta) + self.F3

    def reference(self, t: float, theta: float) -> tuple[float, float, float]:
        """The approach reference: the quintic with zero rate and acceleration at both
        ends, as polynomial coefficients in t (numpy), from the angle at the switch-on."""
        if self.approach_time <= 0.0:
            return self.theta_d, 0.0, 0.0
        import numpy as np

        start = theta if self.start is None else self.start
        big_t = self.approach_time
        tau = min(max(t - self.t_on, 0.0), big_t)
        # theta_r(tau) = start + (theta_d - start) (10 (tau/T)^3 - 15 (tau/T)^4 + 6 (tau/T)^5)
        coeffs = (self.theta_d - start) * np.array([6 / big_t**5, -15 / big_t**4,
                                                    10 / big_t**3, 0.0, 0.0, 0.0])
        coeffs[-1] += start
        return (float(np.polyval(coeffs, tau)), float(np.polyval(np.polyder(coeffs), tau)),
                float(np.polyval(np.polyder(coeffs, 2), tau)))

    def outputs(self, t: float, x) -> dict[str, float]:
        """``tau, s, phi, eta, alpha, w`` at sample time ``t`` (states unchanged)."""
        theta, q, thd, qd = x
        ref, ref_d, ref_dd = self.reference(t, theta)
        e = theta - ref
        s = thd - ref_d + self.lam * e
        eta = self.eta_at(theta)
        k = eta + self.F3
        phi_dot = k - self.lam * self.phi
        s0 = s if self.s0 is None else self.s0
        s_n = (s0 - s) / s0 if s0 != 0.0 else 0.0
        alpha = alpha_fis(s_n, *self.alpha_args) if self.fuzzy else 0.0
        on = t >= self.t_on - 1e-9
        ratio = s_n if self.v2_window == 1 else 1.0 - s_n
        v2 = self.v2 and on and 0.02 <= ratio <= 0.33 and abs(s) * e * e > 1e-300
        w_dot = 0.0
        kbar = k - phi_dot
        if v2:
            e2 = e * e
            w_dot = (alpha - eta + phi_dot - self.F3) * (1 + self.w * e2) / (abs(s) * e2) \
                - 2 * thd * self.w / e
            kbar = eta - phi_dot + self.F3 + abs(s) * (w_dot * e2 + 2 * e * thd * self.w) \
                / (1 + self.w * e2)
        tau = 0.0
        if on:
            drift = self.coupling_scale * g_hat_r1(q, thd, qd) + self.modal_damping * qd
            tau_eq = (-drift + ref_dd - (self.lam + self.hub_damping) * (thd - ref_d)) / b1(q)
            tau = tau_eq - kbar * sat(s / self.phi) / b1(q)
            # the link's rigid inertia beyond the hub: J0 - (m J0 - c^2) / m
            cst = _ONE_MODE.constants
            m, c = float(cst["Mq"][0, 0]), float(cst["c"][0])
            tau += self.rigid_feedforward * (c * c / m) * ref_dd
        return {"tau": tau, "s": s, "phi": self.phi, "eta": eta, "alpha": alpha,
                "w": self.w, "k": k, "w_dot": w_dot}

    def advance(self, t: float, h: float, x) -> None:
        """Latch ``s0`` at the first step, then move Phi (exactly) and w (Euler) to ``t + h``."""
        if self.start is None and t >= self.t_on - 1e-9:
            self.start = x[0]
        if self.s0 is None:
            self.s0 = x[2] + self.lam * (x[0] - self.theta_d)
        out = self.outputs(t, x)
        steady = out["k"] / self.lam
        self.phi = steady + (self.phi - steady) * math.exp(-self.lam * h)
        self.w += h * out["w_dot"]
