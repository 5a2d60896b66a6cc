"""Torque profiles for open-loop runs of the plant (tests, benchmarks, demos)."""

from __future__ import annotations

import math

__all__ = ["paper_like_torque"]


def paper_like_torque(t: float, peak: float = 230.0) -> float:
    """A hub-torque history shaped like the paper's CSMC torque (Fig. 11a).

    Zero until the controller switches on at 0.02 s, a rise over a few tens of
    milliseconds to about ``peak`` N m, a decay, a braking phase of opposite
    sign and a slow settle. It is an open-loop stand-in for the closed loop,
    smooth after 0.02 s, used to exercise the plant at realistic amplitudes.

    Parameters
    ----------
    t : float
        Time [s].
    peak : float
        Approximate peak torque [N m].
    """
    if t < 0.02:
        return 0.0
    s = t - 0.02
    rise = 1.0 - math.exp(-s / 0.03)
    return peak * rise * (math.exp(-s / 0.35) - 0.35 * math.sin(2.0 * math.pi * s / 2.6))
