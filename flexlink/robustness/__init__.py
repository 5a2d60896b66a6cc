"""The robustness map: which points of the uncertainty envelope hold, per loop and design.

A sweep over the envelope (:data:`flexlink.designs.DEFAULT_ENVELOPE`: Young's modulus
and payload) for each loop (CSMC / FSMC, on true states / on the observer's estimates)
and each named design, one row per point, judged by :func:`verdict`:

``hold``
    the run completed, the hub angle settled in the 2 % band around theta_d, and the
    arm is quiet at rest: rms tip deflection at rest <= :data:`TIP_RMS_LIMIT` and rms
    torque at rest <= :data:`TORQUE_RMS_LIMIT` (the summary's ``rms_*_at_rest``,
    over the run after :data:`flexlink.orchestrator.metrics.REST_FROM`);
``vibrates``
    it settled but is not quiet at rest (or ended before the rest window);
``unsettled``
    it completed without staying in the band;
``failed``
    an FMU failed (the instance is named in the cell).

:func:`run_map` runs the sweep through the sweep machinery
(:func:`~flexlink.orchestrator.sweep.run_sweep`) and writes the map into the sweep's
folder before it is put in place: ``map.md`` (a table per design and loop),
``map.json`` (the counts), and one PNG heat map per metric
(:data:`METRICS`: settling time, peak torque, rms torque at rest), every loop a row
and every design a column, side by side. This is what ``flexlink robustness`` runs.

Modules: :mod:`.verdicts` (a point's verdict and its limits), :mod:`.envelope_map`
(the loops, the grid, the cells), :mod:`.report` (``map.md``, ``map.json``, the heat
maps), :mod:`.run` (the map's sweep).
"""

from .envelope_map import (
    E_AXIS,
    GRID_POINTS,
    LOOPS,
    METRICS,
    PAYLOAD_AXIS,
    Cell,
    RobustnessMap,
    envelope_grid,
    loop_label,
    loop_name,
)
from .report import heat_map, map_files, map_table, write_map
from .run import MapRun, map_spec, run_map
from .verdicts import MARKS, TIP_RMS_LIMIT, TORQUE_RMS_LIMIT, VERDICTS, failed_instance, verdict

__all__ = ["TIP_RMS_LIMIT", "TORQUE_RMS_LIMIT", "LOOPS", "VERDICTS", "MARKS", "METRICS",
           "GRID_POINTS", "E_AXIS", "PAYLOAD_AXIS", "verdict", "failed_instance",
           "envelope_grid", "RobustnessMap", "Cell", "map_table", "heat_map", "write_map",
           "map_spec", "run_map", "map_files", "loop_label", "loop_name", "MapRun"]
