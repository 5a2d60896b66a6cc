"""Export flexlink's FMUs for other FMI tools: reference runs, an SSP package, host set-up.

:func:`write_export` writes the bundle ``flexlink export DIR`` makes. One module
per concept:

:mod:`.references`
    one reference run per FMU in the FMI cross-check layout (``<Model>_in.csv``,
    ``_ref.csv``, ``_ref.opt``): :func:`write_reference_run`,
    :func:`read_reference_run`, :func:`rerun_reference`;
:mod:`.ssp`
    the closed loop as an SSP 1.0 package: :func:`write_ssp`, :func:`ssd_xml`;
:mod:`.masters`
    foreign masters: :func:`simulate_ssp_fmpy`, :func:`simulate_ssp_libcosim`,
    and flexlink's model of them, :func:`simulate_jacobi`;
:mod:`.host`
    what a non-Python host may set to choose the FMUs' Python: :func:`host_environment`;
:mod:`.bundle`
    the bundle for one master schedule and step, and what it refuses:
    :func:`write_export`;
:mod:`.readme`
    the bundle's README: which master it is for, how to run it.

The package itself is callable: ``flexlink.export(out, master="jacobi", ...)`` is
:func:`flexlink.api.export`. (``flexlink.export`` names this package as soon as any
of its modules is imported, so a function of that name in :mod:`flexlink` would be
replaced by it; the package calls the function instead.)
"""

import sys as _sys
import types as _types

from .bundle import (
    MANIFEST,
    ExportRefusedError,
    OverwriteWarning,
    UnvalidatedExportWarning,
    write_export,
)
from .host import HOST_ENVIRONMENT_TEMPLATE, host_environment
from .masters import simulate_jacobi, simulate_ssp_fmpy, simulate_ssp_libcosim
from .references import (
    REFERENCE_REL_TOL,
    ReferenceRun,
    default_experiment,
    read_reference_run,
    reference_inputs,
    rerun_reference,
    write_reference_run,
)
from .ssp import ssd_xml, ssp_parameter_set, write_ssp

__all__ = [
    "REFERENCE_REL_TOL",
    "HOST_ENVIRONMENT_TEMPLATE",
    "ReferenceRun",
    "default_experiment",
    "reference_inputs",
    "rerun_reference",
    "write_reference_run",
    "read_reference_run",
    "ssd_xml",
    "write_ssp",
    "ssp_parameter_set",
    "simulate_jacobi",
    "simulate_ssp_fmpy",
    "simulate_ssp_libcosim",
    "host_environment",
    "write_export",
    "MANIFEST",
    "ExportRefusedError",
    "OverwriteWarning",
    "UnvalidatedExportWarning",
]


class _CallablePackage(_types.ModuleType):
    """This package, callable as :func:`flexlink.api.export`."""

    def __call__(self, *args, **kwargs):
        from flexlink.api import export

        return export(*args, **kwargs)


_sys.modules[__name__].__class__ = _CallablePackage
