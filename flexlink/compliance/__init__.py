"""A compliance suite for FMI 2.0 and 3.0 co-simulation FMUs (``flexlink fmus check``).

It checks any FMI 2.0 or 3.0 co-simulation FMU, flexlink's by default, in two parts
(an FMI 3.0 FMU with FMI 3.0's calls and names: ``fmi3DoStep``, ``fmi3Error``, ...):

* **static** (the archive and its ``modelDescription.xml``, read in this process,
  no FMU code loaded): fmpy's validation, the ``ModelStructure`` (every output in
  ``Outputs`` and, unless ``initial="exact"``, in ``InitialUnknowns``),
  dependencies consistent with causality, units defined in ``UnitDefinitions``,
  unique value references;
* **runtime** (the C API through fmpy, in a *worker subprocess*, so that an FMU
  that crashes or hangs fails the check it was in instead of killing the checker):
  the life cycle (instantiate, setup, initialization mode, get/set of every
  variable where its causality and variability allow it, ``doStep`` with varying
  step sizes, finite outputs, terminate, free), reset and run again, several
  instances side by side, repeated instantiate/free cycles without memory growth,
  FMU state get/set rollback (when claimed), forbidden calls answered with
  ``fmi2Error`` (setting an output, a fixed parameter after initialization, a
  non-finite input followed by ``doStep``) and the reproduction of the FMU's
  reference run (``<Model>_in.csv``, ``<Model>_ref.csv``, ``<Model>_ref.opt``).

Every check has a name, a status (``pass``, ``fail`` or ``skip``) and a one-line
detail; all checks run, whatever failed before. When the worker dies (a signal,
``fmi2Fatal``, a timeout) the check it was in fails with that reason and a fresh

The package, one job per module: :mod:`.static` (the static checks, each a
function returning its problems), :mod:`.runtime` (the table of runtime
checks), :mod:`.session` (the FMU as the checks drive it, over the master's FMI
boundary :class:`~flexlink.orchestrator.fmi.FmuInstance`), :mod:`.harness` (the
crash-isolated worker processes), :mod:`.report` (results and the table) and
:mod:`.suite` (:func:`check_fmu`, :func:`check_fmus`).
"""

from .report import CheckResult, FmuReport, format_table
from .runtime import RUNTIME_CHECKS, read_reference_files
from .static import STATIC_CHECKS
from .suite import check_fmu, check_fmus

__all__ = [
    "CheckResult",
    "FmuReport",
    "RUNTIME_CHECKS",
    "STATIC_CHECKS",
    "check_fmu",
    "check_fmus",
    "format_table",
    "read_reference_files",
]
