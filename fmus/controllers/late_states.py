"""Late state inputs brought to the controller's time on the test bed's own model.

A controller whose state inputs arrive a step late (a Jacobi master) takes its law at
their prediction over the lag. On the design model (:class:`flexlink.nominal.ZohPredictor`,
one mode) that prediction misses what the test bed's second elastic mode does over the
step; at 2 ms (the second mode, 265 Hz, beyond the step's Nyquist frequency) the loop on
the true states of the two-mode plant then diverges, whatever one-step correction is
added (:func:`flexlink.nominal.lag_correction`). The plant's true states are the
link's: :class:`LinkStatePredictor` predicts them on the link itself
(:class:`flexlink.physics.LinkModel` linearised at rest, the plant's modes), its modes
beyond the four inputs (``q2``, ``q2_dot``) estimated from the inputs as they arrive by
a steady-state current estimator (the Kalman kind's Riccati solution,
:func:`~flexlink.fmus.observer.kalman.riccati_doubling`, with the four inputs as
measurements of small variance). Pure numpy; no FMI.
"""

from __future__ import annotations

import numpy as np

from ...nominal import DesignModel, lag_correction, late_radius, loop_radius, zoh
from ...physics import LinkModel, LinkParameters
from ..observer.kalman import process_noise_covariances, riccati_doubling

__all__ = ["LinkStatePredictor", "link_late_loop", "link_late_radius", "link_prediction_used"]

#: Variances of the four inputs as measurements [rad^2, m^2, (rad/s)^2, (m/s)^2]: true
#: states, exact but for the linear model's own error (the stiffening, the nonlinear
#: inertia), which the rates carry most of.
INPUT_VARIANCES = (1e-10, 1e-12, 1e-6, 1e-6)
#: Spectral densities of the white acceleration noise on the hub and on each mode (the
#: Kalman observer kind's defaults).
PROCESS_NOISE = (9e-6, 9e-6)


class LinkStatePredictor:
    """One-step prediction of the four states on the test-bed model, from late inputs.

    Parameters
    ----------
    modes : {1, 2}
        Elastic modes of the link the inputs are the states of (the plant's).
    h : float
        Communication step [s].
    params : LinkParameters, optional
        The link (the paper's by default).
    """

    def __init__(self, modes: int, h: float, params: LinkParameters | None = None) -> None:
        if modes not in (1, 2):
            raise ValueError(f"state_model_modes = {modes!r}: allowed are 1 and 2 (0: the "
                             "design model)")
        link = LinkModel((params or LinkParameters()).replace(n_modes=modes))
        a, b = link.linear_system()
        self.h = float(h)
        self.ad, self.bd = zoh(a, b, h)
        self.c = link.design_states()
        q_hub, q_modal = process_noise_covariances(a, h)
        qd = PROCESS_NOISE[0] * q_hub + PROCESS_NOISE[1] * q_modal
        r = np.diag(INPUT_VARIANCES)
        p = riccati_doubling(self.ad.T, self.c.T @ np.linalg.solve(r, self.c), qd)
        #: ``M = P C' (C P C' + R)^-1``: the steady-state correction of the prior.
        self.gain = np.linalg.solve(self.c @ p @ self.c.T + r, self.c @ p).T
        #: ``(time, prior)``: the model's state predicted for the next input's time.
        self._prior: tuple[float, np.ndarray] | None = None

    def state_after(self, x, time: float, torques) -> tuple[float, float, float, float]:
        """The four states ``len(torques)`` steps after the inputs ``x`` taken at ``time``,
        each torque held over its step. ``x`` corrects the prior made for ``time`` (on
        the first call, or after a gap, the inputs lifted: the other modes at rest)."""
        x = np.asarray(x, dtype=float)
        prior = self._prior
        if prior is None or abs(prior[0] - time) > 0.5 * self.h:
            state = self.c.T @ x
        else:
            state = prior[1] + self.gain @ (x - self.c @ prior[1])
        for i, tau in enumerate(torques):
            state = self.ad @ state + self.bd * tau
            if i == 0:
                self._prior = (time + self.h, state)
        return tuple((self.c @ state).tolist())


def link_late_loop(h: float, gain, modes: int = 2,
                   params: LinkParameters | None = None) -> np.ndarray:
    """The loop on the test bed's true states with the controller one step late and
    :class:`LinkStatePredictor`: ``tau_k = K C z_k``, ``z_k = Ad (z + M (u - C z))_(k-1) +
    Bd tau_(k-1)``, ``u_k = C p_k`` (the timing of :func:`flexlink.nominal.lag_correction`'s
    late loop). State ``[p, u_(k-1), z_(k-1), tau_(k-1)]``; the law ``gain`` (``K``)."""
    predictor = LinkStatePredictor(modes, h, params)
    ad, bd, c, m = predictor.ad, predictor.bd, predictor.c, predictor.gain
    n = ad.shape[0]
    k = np.asarray(gain, dtype=float) @ c  # the law on the model's state
    z_z, z_u, z_tau = ad @ (np.eye(n) - m @ c), ad @ m, bd
    size = n + 4 + n + 1
    u_at, z_at, tau_at = slice(n, n + 4), slice(n + 4, 2 * n + 4), 2 * n + 4
    loop = np.zeros((size, size))
    loop[z_at, z_at], loop[z_at, u_at], loop[z_at, tau_at] = z_z, z_u, z_tau
    loop[tau_at] = k @ loop[z_at]  # tau_k = K C z_k
    loop[:n, :n] = ad  # the plant is the model: the nominal test bed
    loop[:n] += np.outer(bd, loop[tau_at])
    loop[u_at, :n] = c
    return loop


def link_late_radius(h: float, gain, modes: int = 2, reaching: bool = False) -> float:
    """``max |z|`` of :func:`link_late_loop`: below 1 the late loop is stable (``reaching``:
    ``gain`` is the reaching phase's, its rigid-body angle mode left out,
    :func:`flexlink.nominal.loop_radius`)."""
    return loop_radius(link_late_loop(h, gain, modes), reaching)


def link_prediction_used(h: float, gain, modes: int, design: DesignModel | None = None,
                         reaching_gain=None) -> bool:
    """Whether a controller whose state inputs follow a link of ``modes`` modes (its true
    states, or a Kalman observer's estimates on that link), one step late at the step
    ``h`` with the law ``gain``, predicts them on the link (:class:`LinkStatePredictor`).

    Where the design model's late loop, with its lag correction
    (:func:`flexlink.nominal.lag_correction`), is unstable on that link inside the
    boundary layer and the link's own prediction takes it closer to the on-time loop (the
    paper's law at 1.5 and 2 ms on two modes: radius 1.62 -> 1.03 and 1.33 -> 0.991, the
    on-time loop's own); or, with ``reaching_gain`` (the law's equivalent control alone),
    where it is stable inside the boundary layer but not in the reaching phase, and the
    link's prediction keeps the boundary layer stable and takes the reaching phase closer
    (the paper's law at 1.18-1.24 ms: 1.08 -> 0.977, the boundary layer 0.994 -> 0.992).
    """
    plant = LinkParameters(n_modes=modes)
    correction = lag_correction(h, gain, design, plant)
    if correction.radius >= 1.0:
        return link_late_radius(h, gain, modes) < correction.radius
    if reaching_gain is None:
        return False
    late = late_radius(h, reaching_gain, correction.gain, design, plant, reaching=True)
    return (late >= 1.0 and link_late_radius(h, gain, modes) < 1.0
            and link_late_radius(h, reaching_gain, modes, reaching=True) < late)
