"""flexlink: FMI co-simulation of a flexible robot arm (Chalhoub et al. 2006)."""

__version__ = "0.1.0"
