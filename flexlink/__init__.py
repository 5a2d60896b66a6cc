"""flexlink: FMI co-simulation of a flexible robot arm (Chalhoub et al. 2006).

The Python API (:mod:`flexlink.api`), imported on first use so that ``import
flexlink`` stays cheap:

- :func:`flexlink.simulate` runs the closed loop (the options of ``flexlink cosim
  run``) and returns a :class:`~flexlink.api.SimulationResult`;
- ``flexlink.export(out, ...)`` writes the FMUs and an SSP (``flexlink export``);
- :func:`flexlink.sweep` runs a grid of co-simulations and returns a DataFrame
  (``flexlink sweep``).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"
__all__ = ["simulate", "export", "sweep", "SimulationResult", "ConfigError", "__version__"]

#: Names of :mod:`flexlink.api` offered here.
_API = ("simulate", "sweep", "SimulationResult", "ConfigError")


def __getattr__(name: str) -> object:
    if name == "export":  # the package flexlink.export, callable as flexlink.api.export
        return importlib.import_module("flexlink.export")
    if name in _API:
        return getattr(importlib.import_module("flexlink.api"), name)
    raise AttributeError(f"module 'flexlink' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
