"""Assumed-modes model of the single flexible link (Chalhoub et al. 2006, section 2).

This module is the one definition of the plant's physics: every other part of
flexlink (the plant FMU, the controllers' exact ``b1``, the observer's ``b1`` and
``b2``, the reference runner and the tests) builds on :class:`LinkModel`.

The link is an aluminium tube of length ``L`` clamped to a hub that rotates in the
horizontal plane, with a point payload at its free end. The transverse deflection
is ``W(x, t) = sum_i phi_i(x) q_i(t)`` where ``phi_i`` are the clamped-free
Euler-Bernoulli eigenfunctions of the bare beam, normalised so that
``int_0^L phi_i^2 dx = L`` (so ``phi_1(L) = +2`` and ``phi_2(L) = -2``).

With the generalised coordinates ``p = [theta, q_1 .. q_N]`` Lagrange's equations
read (eq. 7 of the paper)::

    M(q) p'' = [tau - 2 thetadot q^T M_q qdot,
                thetadot^2 (M_q - K_g) q - K q]

with ``M(q) = [[J0 + q^T M_q q, c^T], [c, M_q]]``. The centrifugal stiffening of
eq. 5-6 enters as the generalised force ``-thetadot^2 K_g q`` on the modal
equations only; it is not derived from a potential, so ``T + U`` is conserved only
once its work ``-thetadot^2 q^T K_g qdot`` is counted (see
:meth:`LinkModel.stiffening_power`).

Everything is computed from the physical parameters; no number is copied from the
paper's Appendix A (the tests compare against it instead).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = [
    "LinkParameters",
    "LinkModel",
    "ModelParameterError",
    "clamped_free_roots",
]

#: Gauss-Legendre nodes used for the modal integrals; the integrands are smooth
#: (products of hyperbolic and trigonometric functions), so 48 nodes integrate
#: them to machine precision for the first modes.
_QUADRATURE_NODES = 48


class ModelParameterError(ValueError):
    """Raised when link parameters are invalid; lists every problem at once."""


@dataclass(frozen=True)
class LinkParameters:
    """Physical parameters of the link (defaults: Table 3 of the paper).

    Parameters
    ----------
    length : float
        Beam length L [m].
    outer_radius, inner_radius : float
        Radii of the annular cross-section [m]. The area, and so ``rho A``, is
        computed from them (model-facts.md: Table 3's printed area does not
        reproduce Appendix A).
    density : float
        Density of aluminium [kg/m^3].
    payload_mass : float
        Tip payload mass m_P [kg].
    youngs_modulus : float
        Young's modulus E [Pa]; 71.70 GPa reproduces Appendix A.
    n_modes : int
        Number of elastic modes N, 1 or 2.
    centrifugal_stiffening : bool
        Include the stiffening force of eq. 5-6. Switch off only to check that
        ``T + U`` is conserved.
    """

    length: float = 2.3
    outer_radius: float = 0.0381
    inner_radius: float = 0.0349
    density: float = 2707.0
    payload_mass: float = 3.405
    youngs_modulus: float = 71.70e9
    n_modes: int = 2
    centrifugal_stiffening: bool = True

    def problems(self) -> list[str]:
        """Return a description of every invalid field (empty when valid)."""
        found = []
        for name in ("length", "outer_radius", "density", "payload_mass", "youngs_modulus"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                found.append(f"{name} = {value!r}: must be a finite number > 0")
        inner = self.inner_radius
        if not (isinstance(inner, (int, float)) and math.isfinite(inner) and inner >= 0):
            found.append(f"inner_radius = {inner!r}: must be a finite number >= 0")
        elif isinstance(self.outer_radius, (int, float)) and inner >= self.outer_radius:
            found.append(
                f"inner_radius = {inner!r}: must be smaller than "
                f"outer_radius = {self.outer_radius!r}"
            )
        if self.n_modes not in (1, 2) or isinstance(self.n_modes, bool):
            found.append(f"n_modes = {self.n_modes!r}: allowed values are 1 and 2")
        return found

    def validate(self) -> None:
        """Raise :class:`ModelParameterError` naming every invalid field."""
        found = self.problems()
        if found:
            raise ModelParameterError("invalid link parameters: " + "; ".join(found))

    def replace(self, **changes) -> LinkParameters:
        """Return a copy with some fields changed (unknown names raise)."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ModelParameterError(
                f"unknown link parameter(s) {unknown}: allowed are {sorted(known)}"
            )
        return LinkParameters(**{**asdict(self), **changes})

    @property
    def area(self) -> float:
        """Cross-sectional area pi (Ro^2 - Ri^2) [m^2]."""
        return math.pi * (self.outer_radius**2 - self.inner_radius**2)

    @property
    def second_moment_of_area(self) -> float:
        """Second moment of area pi/4 (Ro^4 - Ri^4) [m^4]."""
        return math.pi / 4.0 * (self.outer_radius**4 - self.inner_radius**4)

    @property
    def mass_per_length(self) -> float:
        """rho A [kg/m]."""
        return self.density * self.area


def clamped_free_roots(count: int) -> np.ndarray:
    """Roots ``beta_i L`` of ``1 + cos(bL) cosh(bL) = 0``, the clamped-free beam.

    Parameters
    ----------
    count : int
        Number of roots wanted.

    Returns
    -------
    numpy.ndarray
        The first ``count`` roots, ascending (1.8751, 4.6941, 7.8548, ...).
    """
    # Newton's method on ``cos(b) + 1/cosh(b)`` (the equation divided by cosh,
    # so it stays O(1)), started at the asymptote ``(i + 1/2) pi`` of the i-th
    # root; it converges in at most 5 iterations. No scipy: this runs inside every
    # FMU, where importing scipy.optimize for ``brentq`` cost 0.3 s of start-up.
    # The roots the model uses are bit for bit those of
    # ``brentq(cos(b) + 1/cosh(b), (i + 1/2) pi -+ 1, xtol=1e-15)`` (tested).
    roots = []
    for i in range(count):
        b = (i + 0.5) * math.pi
        for _ in range(50):
            value = math.cos(b) + 1.0 / math.cosh(b)
            step = value / (-math.sin(b) - math.tanh(b) / math.cosh(b))
            b -= step
            if abs(step) <= 1e-16 * b:
                break
        roots.append(b)
    return np.array(roots)


class LinkModel:
    """Assumed-modes model of the flexible link with N = 1 or 2 elastic modes.

    The state vector is ``x = [theta, q_1 .. q_N, thetadot, qdot_1 .. qdot_N]``
    (the paper's ordering ``[theta, q21, q22, thetadot, q21dot, q22dot]``).

    Parameters
    ----------
    params : LinkParameters, optional
        Physical parameters; the paper's by default.

    Attributes
    ----------
    modal_mass : numpy.ndarray
        ``M_q[i, j] = rho A int phi_i phi_j dx + m_P phi_i(L) phi_j(L)`` [kg].
    coupling : numpy.ndarray
        ``c_i = rho A int x phi_i dx + m_P L phi_i(L)`` [kg m].
    hub_inertia : float
        ``J0 = rho A L^3 / 3 + m_P L^2`` [kg m^2] (rigid link about the hub).
    stiffness : numpy.ndarray
        ``K[i, j] = E I int phi_i'' phi_j'' dx`` [N/m] (diagonal).
    stiffening : numpy.ndarray
        ``K_g[i, j] = int (rho A (L^2 - x^2) / 2 + m_P L) phi_i' phi_j' dx`` [kg];
        zero when ``params.centrifugal_stiffening`` is false.
    """

    def __init__(self, params: LinkParameters | None = None) -> None:
        self.params = params if params is not None else LinkParameters()
        self.params.validate()
        p = self.params
        n = p.n_modes
        self.n_modes = n
        self.n_coordinates = n + 1
        self.n_states = 2 * (n + 1)

        self.beta_l = clamped_free_roots(n)
        self.beta = self.beta_l / p.length
        bl = self.beta_l
        self._sigma = (np.cosh(bl) + np.cos(bl)) / (np.sinh(bl) + np.sin(bl))

        nodes, weights = np.polynomial.legendre.leggauss(_QUADRATURE_NODES)
        x = 0.5 * p.length * (nodes + 1.0)
        w = 0.5 * p.length * weights
        phi = self.mode_shapes(x)
        dphi = self.mode_shapes(x, derivative=1)
        ddphi = self.mode_shapes(x, derivative=2)
        phi_tip = self.mode_shapes(np.array([p.length]))[:, 0]
        rho_a = p.mass_per_length
        m_p = p.payload_mass
        length = p.length

        self.tip_shape = phi_tip
        self.modal_mass = rho_a * (phi * w) @ phi.T + m_p * np.outer(phi_tip, phi_tip)
        self.coupling = rho_a * (phi * w) @ x + m_p * length * phi_tip
        self.hub_inertia = rho_a * length**3 / 3.0 + m_p * length**2
        stiffness = p.youngs_modulus * p.second_moment_of_area * (ddphi * w) @ ddphi.T
        # The eigenfunctions are orthogonal: keep K exactly diagonal.
        self.stiffness = np.diag(np.diag(stiffness))
        axial = 0.5 * rho_a * (length**2 - x**2) + m_p * length
        stiffening = (dphi * axial * w) @ dphi.T
        self.stiffening = stiffening if p.centrifugal_stiffening else np.zeros_like(stiffening)

        self.rest_mass_matrix = self.mass_matrix(np.zeros(n))

    # ------------------------------------------------------------------ shapes
    def mode_shapes(self, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Mode shapes ``phi_i(x)`` or their ``derivative``-th x-derivative.

        Parameters
        ----------
        x : array_like
            Positions along the beam [m], shape (m,).
        derivative : int
            0, 1 or 2.

        Returns
        -------
        numpy.ndarray
            Shape (N, m).
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        b = self.beta[:, None]
        bx = b * x[None, :]
        s = self._sigma[:, None]
        if derivative == 0:
            return np.cosh(bx) - np.cos(bx) - s * (np.sinh(bx) - np.sin(bx))
        if derivative == 1:
            return b * (np.sinh(bx) + np.sin(bx) - s * (np.cosh(bx) - np.cos(bx)))
        if derivative == 2:
            return b**2 * (np.cosh(bx) + np.cos(bx) - s * (np.sinh(bx) + np.sin(bx)))
        raise ValueError(f"derivative = {derivative!r}: allowed values are 0, 1 and 2")

    def beam_shape(self, x: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Deflection ``W(x, t)`` [m] at positions ``x`` for modal coordinates ``q``."""
        return np.asarray(q, dtype=float) @ self.mode_shapes(x)

    def tip_deflection(self, q: np.ndarray) -> float:
        """Tip deflection ``W(L, t) = sum_i phi_i(L) q_i`` [m]."""
        return float(self.tip_shape @ np.asarray(q, dtype=float))

    def tip_position(self, theta: float, q: np.ndarray) -> tuple[float, float]:
        """Payload position ``(X, Y)`` in the inertial frame [m]."""
        w = self.tip_deflection(q)
        length = self.params.length
        c, s = math.cos(theta), math.sin(theta)
        return length * c - w * s, length * s + w * c

    # ---------------------------------------------------------------- dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Mass matrix ``M(q)`` of eq. 7, shape (N+1, N+1)."""
        q = np.asarray(q, dtype=float)
        n = self.n_coordinates
        m = np.empty((n, n))
        m[0, 0] = self.hub_inertia + q @ self.modal_mass @ q
        m[0, 1:] = self.coupling
        m[1:, 0] = self.coupling
        m[1:, 1:] = self.modal_mass
        return m

    def generalised_forces(self, x: np.ndarray, tau: float) -> np.ndarray:
        """Right-hand side of eq. 7, ``[gbar_1 + tau, gbar_2, ..]``."""
        n = self.n_coordinates
        q = x[1:n]
        thetadot = x[n]
        qdot = x[n + 1 :]
        mq = self.modal_mass @ q
        forces = np.empty(n)
        forces[0] = tau - 2.0 * thetadot * (mq @ qdot)
        forces[1:] = thetadot**2 * (mq - self.stiffening @ q) - self.stiffness @ q
        return forces

    def accelerations(self, x: np.ndarray, tau: float) -> np.ndarray:
        """Generalised accelerations ``[thetaddot, qddot]`` at state ``x``."""
        n = self.n_coordinates
        return np.linalg.solve(self.mass_matrix(x[1:n]), self.generalised_forces(x, tau))

    def state_derivative(self, t: float, x: np.ndarray, tau: float) -> np.ndarray:
        """``dx/dt = f(t, x, tau)``, eq. 7 as a first-order system.

        Parameters
        ----------
        t : float
            Time [s] (the model is autonomous; kept for the ``f(t, x, u)`` form).
        x : numpy.ndarray
            State ``[theta, q, thetadot, qdot]``.
        tau : float
            Hub torque [N m].
        """
        n = self.n_coordinates
        return np.concatenate((x[n:], self.accelerations(x, tau)))

    def input_gain(self, q: np.ndarray) -> np.ndarray:
        """``b(q) = M(q)^-1 e_1``: how the torque enters each acceleration.

        For the one-mode model, ``b[0]`` and ``b[1]`` are the paper's ``b1`` and
        ``b2`` (Appendix A: ``18.19 / (330.85 q^2 + 5.86)`` and
        ``-21.64 / (330.85 q^2 + 5.86)``).
        """
        e1 = np.zeros(self.n_coordinates)
        e1[0] = 1.0
        return np.linalg.solve(self.mass_matrix(q), e1)

    # ------------------------------------------------------------------ energy
    def kinetic_energy(self, x: np.ndarray) -> float:
        """Kinetic energy of beam and payload, eq. 3 [J]."""
        n = self.n_coordinates
        v = x[n:]
        return 0.5 * float(v @ self.mass_matrix(x[1:n]) @ v)

    def strain_energy(self, x: np.ndarray) -> float:
        """Strain energy ``1/2 q^T K q``, eq. 4 [J]."""
        q = x[1 : self.n_coordinates]
        return 0.5 * float(q @ self.stiffness @ q)

    def energy(self, x: np.ndarray) -> float:
        """Total mechanical energy ``T + U`` [J]."""
        return self.kinetic_energy(x) + self.strain_energy(x)

    def stiffening_power(self, x: np.ndarray) -> float:
        """Power of the centrifugal stiffening force, ``-thetadot^2 q^T K_g qdot`` [W]."""
        n = self.n_coordinates
        q = x[1:n]
        return -float(x[n] ** 2 * (q @ self.stiffening @ x[n + 1 :]))

    # ---------------------------------------------------------- linearisation
    def linear_system(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of the model linearised at rest (``x = 0``, ``tau = 0``)."""
        n = self.n_coordinates
        m_inv = np.linalg.inv(self.rest_mass_matrix)
        k_full = np.zeros((n, n))
        k_full[1:, 1:] = self.stiffness
        a = np.zeros((2 * n, 2 * n))
        a[:n, n:] = np.eye(n)
        a[n:, :n] = -m_inv @ k_full
        b = np.zeros(2 * n)
        b[n:] = m_inv[:, 0]
        return a, b

    def design_states(self) -> np.ndarray:
        """The rows that pick the design model's ``theta, q1, theta_dot, q1_dot`` out of
        this model's state ``[theta, q_1 .. q_N, theta_dot, q_1dot .. q_Ndot]``."""
        n = self.n_coordinates
        pick = np.zeros((4, 2 * n))
        for row, col in enumerate((0, 1, n, n + 1)):
            pick[row, col] = 1.0
        return pick

    def clamped_frequencies(self) -> np.ndarray:
        """Natural frequencies [Hz] with the hub clamped (theta fixed), payload on."""
        eig = np.linalg.eigvals(np.linalg.solve(self.modal_mass, self.stiffness))
        return np.sort(np.sqrt(eig.real)) / (2.0 * math.pi)

    def free_hub_frequencies(self) -> np.ndarray:
        """Angular frequencies [rad/s] of the elastic modes with the hub free."""
        a, _ = self.linear_system()
        eig = np.linalg.eigvals(a)
        omega = np.sort(np.abs(eig.imag))
        return np.unique(np.round(omega[omega > 1e-6], 9))

    # ------------------------------------------------------ one-mode summary
    def appendix_a_coefficients(self) -> dict[str, float]:
        """The numeric coefficients of Appendix A, computed from this model.

        Only defined for the one-mode model. The names follow the printed
        expressions: ``thetaddot = -q (c_tt_q thetadot qdot - c_tt_w thetadot^2
        - c_tt_k) / (d_q q^2 + d_0) + b1_num tau / (d_q q^2 + d_0)`` and
        ``qddot = -q (c_qq_k - c_qq_tq thetadot qdot + c_qq_w thetadot^2 + c_qq_qk q^2
        + c_qq_qw q^2 thetadot^2) / (..) - b2_num tau / (..)``.
        """
        if self.n_modes != 1:
            raise ValueError(f"n_modes = {self.n_modes}: Appendix A is the one-mode model")
        m = float(self.modal_mass[0, 0])
        c = float(self.coupling[0])
        j0 = self.hub_inertia
        k = float(self.stiffness[0, 0])
        kg = float(self.stiffening[0, 0])
        return {
            "d_q": m * m,
            "d_0": m * j0 - c * c,
            "b1_num": m,
            "b2_num": c,
            "c_tt_q": 2.0 * m * m,
            "c_tt_w": c * (kg - m),
            "c_tt_k": c * k,
            "c_qq_k": j0 * k,
            "c_qq_tq": 2.0 * c * m,
            "c_qq_w": j0 * (kg - m),
            "c_qq_qk": m * k,
            "c_qq_qw": m * (kg - m),
        }
