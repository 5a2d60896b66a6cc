"""Summary metrics of a closed-loop run (closed-loop.md, "Summary metrics")."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["settling_time", "summarise", "ESTIMATED_STATES"]

#: observer output -> the plant output it estimates.
ESTIMATED_STATES = {
    "theta_hat": "theta",
    "q1_hat": "q1",
    "theta_dot_hat": "theta_dot",
    "q1_dot_hat": "q1_dot",
}


def settling_time(t: np.ndarray, y: np.ndarray, target: float, band: float = 0.02) -> float | None:
    """First time after which ``|y - target| <= band |target|`` holds to the end.

    Returns ``None`` when the signal never settles within the run (or ends
    outside the band).
    """
    outside = np.abs(y - target) > band * abs(target)
    if not outside.any():
        return float(t[0])
    last = int(np.nonzero(outside)[0][-1])
    if last == len(t) - 1:
        return None
    return float(t[last + 1])


def _finite_or_none(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def summarise(result, roles: dict[str, str], theta_d: float | None, skip: float = 0.1) -> dict:
    """The summary of a run as a JSON-ready mapping (SI units).

    Parameters
    ----------
    result : RunResult
        The run.
    roles : dict
        ``{"plant": instance, "controller": instance, "observer": instance}``;
        a missing role leaves its metrics ``None``.
    theta_d : float or None
        Hub-angle set-point [rad]; without one (or 0) there is no settling
        time or overshoot.
    skip : float
        Estimation errors are taken after this time [s].
    """
    t = result.time
    summary: dict = {
        "settling_time": None, "overshoot": None, "max_abs_tip_deflection": None,
        "max_abs_torque": None, "max_abs_estimation_error": None,
        "final_time": float(t[-1]) if len(t) else None,
    }
    plant = roles.get("plant")
    if plant is None or len(t) == 0:
        return summary
    theta = result.column(f"{plant}.theta")
    if theta_d:
        summary["settling_time"] = settling_time(t, theta, theta_d)
        excess = float(np.max((theta - theta_d) * math.copysign(1.0, theta_d)))
        summary["overshoot"] = max(0.0, excess) / abs(theta_d) * 100.0
    tip = result.column(f"{plant}.tip_deflection")
    summary["max_abs_tip_deflection"] = float(np.max(np.abs(tip)))
    controller = roles.get("controller")
    if controller is not None:
        summary["max_abs_torque"] = float(np.max(np.abs(result.column(f"{controller}.tau"))))
    observer = roles.get("observer")
    if observer is not None:
        late = t > skip
        errors = {}
        for est, true in ESTIMATED_STATES.items():
            if late.any():
                estimate = result.column(f"{observer}.{est}")[late]
                diff = estimate - result.column(f"{plant}.{true}")[late]
                errors[true] = _finite_or_none(float(np.max(np.abs(diff))))
            else:
                errors[true] = None
        summary["max_abs_estimation_error"] = errors
    return summary
