"""A point's verdict: does the loop hold there (:func:`verdict`), and the limits it uses."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["TIP_RMS_LIMIT", "TORQUE_RMS_LIMIT", "VERDICTS", "MARKS", "metric_value", "verdict",
           "failed_instance"]

#: The limits of "quiet at rest": rms tip deflection [m] and rms torque [N m] at rest.
TIP_RMS_LIMIT = 1e-4
TORQUE_RMS_LIMIT = 5.0

#: The verdicts of a point, and "not run" for a point without a row (a stopped sweep).
VERDICTS = ("hold", "vibrates", "unsettled", "failed", "not run")

#: The mark of a cell of each verdict (a point that holds shows its value alone).
MARKS = {"hold": "", "vibrates": "V", "unsettled": "-", "failed": "F", "not run": "n/r"}


def metric_value(value: Any) -> float | None:
    """A ``sweep.csv`` cell (text) or a row's value as a float; ``None`` when missing."""
    if value is None or value == "":
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def verdict(row: Mapping[str, Any]) -> str:
    """``hold``, ``vibrates``, ``unsettled`` or ``failed`` for one sweep row.

    Parameters
    ----------
    row : mapping
        A row of ``sweep.csv`` (text cells, as :class:`csv.DictReader` reads them) or
        :meth:`~flexlink.orchestrator.sweep.PointRow.as_dict` (numbers, ``None``):
        ``status``, ``settling_time``, ``rms_tip_deflection_at_rest`` [m],
        ``rms_torque_at_rest`` [N m].

    Returns
    -------
    str
        ``failed`` unless the status is ``complete``; ``unsettled`` without a settling
        time; ``vibrates`` when a rest metric is above its limit (or missing: the run
        ended before the rest window); else ``hold``.
    """
    if row["status"] != "complete":
        return "failed"
    if metric_value(row["settling_time"]) is None:
        return "unsettled"
    tip = metric_value(row["rms_tip_deflection_at_rest"])
    torque = metric_value(row["rms_torque_at_rest"])
    if tip is None or torque is None or tip > TIP_RMS_LIMIT or torque > TORQUE_RMS_LIMIT:
        return "vibrates"
    return "hold"


def failed_instance(row: Mapping[str, Any]) -> str:
    """The instance a failed row's error names (``plant``, ``observer``...), else ``?``."""
    error = row.get("error") or ""
    return error.split(" failed at ", 1)[0] if " failed at " in error else "?"
