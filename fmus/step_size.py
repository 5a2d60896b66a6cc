"""The step a discretisation is made for: one per communication step, whatever its last bit.

A master that counts time in integer nanoseconds (libcosim) hands each step as the
difference of two floating-point times, so 1 ms arrives as 0.001, 0.0010000000000000002,
0.0009999999999999998 ... as the time grows. Every matrix made per step size (a ZOH, an
ETDRK4 step, an observer gain, a lag design) is made once for the step to nine significant
digits and shared by all of them: a new last bit costs a dictionary entry, not a matrix
exponential and a Riccati solve in the middle of the run. The clock's error grows with
the time (``ulp(t) / h``: 5e-13 of 1 ms at 4 s, 1e-10 at 1000 s), so twelve digits do not
hold it for long; nine keep every step a user gives apart (0.25 ms, 1.5 ms, 1/3 ms to
1e-9 of itself) and hold the clock for hours of simulated time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

__all__ = ["design_step", "per_step"]

T = TypeVar("T")

#: Entries a cache keeps under the steps as given (besides the design steps).
_MAX_ALIASES = 256


def design_step(h: float) -> float:
    """``h`` to nine significant digits: the step the designs for ``h`` are made for."""
    return float(f"{h:.9g}")


def per_step(cache: dict[float, T], h: float, make: Callable[[float], T]) -> T:
    """``cache[h]``, made by ``make(design_step(h))`` once per design step.

    For a cache miss (the caller looks ``h`` up itself first: the per-step case costs
    one ``dict.get``)."""
    step = design_step(h)
    found = cache.get(step)
    if found is None:
        found = cache[step] = make(step)
    if len(cache) < _MAX_ALIASES:
        cache[h] = found
    return found
