"""``flexlink sweep``: many co-simulations on Dask, one row per point.

The Python interface (what ``flexlink sweep`` and ``flexlink paper`` call)::

    from flexlink.orchestrator.scenario import ScenarioOptions
    from flexlink.orchestrator.sweep import SweepSpec, run_sweep

    spec = SweepSpec.from_text(["controller=csmc,fsmc", "plant_modes=1,2"],
                               base=ScenarioOptions(states="true"))
    result = run_sweep(spec, out=Path("runs/cases"), keep_runs=True)
    for row in result.rows:
        row.values, row.status, row.metrics["max_abs_torque"], row.run_dir

Modules: :mod:`.spec` (axes, grid and samples, the ``[sweep]`` table),
:mod:`.plan` (every point made and checked before anything runs),
:mod:`.worker` (one point on a Dask worker, FMU instances reused),
:mod:`.cluster` (reaching or starting the Dask cluster, watching its workers),
:mod:`.engine` (submission, rows as points finish, stops),
:mod:`.output` (``sweep.csv``, ``sweep.json``, kept run folders, resume),
:mod:`.progress` (the progress bar),
:mod:`.worker_logs` (the shutdown race left out of a local cluster's logs).
"""

from .cluster import SchedulerError, dask_client, default_workers
from .engine import SweepResult, run_sweep
from .output import METRIC_COLUMNS, PointRow
from .plan import PointTask, SweepPlan, SweepStopped, plan_sweep
from .spec import MAX_POINTS, Axis, SweepSpec, parse_axis, sweep_from_table
from .worker import PointOutcome, run_point

__all__ = [
    "Axis", "SweepSpec", "parse_axis", "sweep_from_table", "MAX_POINTS",
    "PointTask", "SweepPlan", "SweepStopped", "plan_sweep",
    "PointOutcome", "run_point",
    "PointRow", "METRIC_COLUMNS",
    "SweepResult", "SchedulerError", "run_sweep", "dask_client", "default_workers",
]
