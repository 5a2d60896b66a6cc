"""How much a run writes, and whether it may: ``--max-output`` and the disk's free space.

Light on purpose (no numpy, no FMI): the command line reads :data:`MAX_OUTPUT` for
its option's default when it starts.
"""

from __future__ import annotations

import shutil
from pathlib import Path

__all__ = ["MAX_OUTPUT", "human_bytes", "output_size", "size_problem"]

#: Bytes per value in results.csv (17 significant digits, sign, exponent, comma).
_CSV_BYTES_PER_VALUE = 24
#: Default bound on the results a run may write (``--max-output``).
MAX_OUTPUT = 2e9


def human_bytes(n: float) -> str:
    """``1.5 GB`` and the like (powers of 1000)."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} EB"


def output_size(points: int, columns: int, rerun_save: bool, parquet: bool = False) -> int:
    """Bytes a run's results take, about: ``results.csv`` (and ``run.rrd``, and
    ``results.parquet``: at most 8 bytes a value, a third of the CSV's)."""
    csv = points * (columns + 1) * _CSV_BYTES_PER_VALUE
    return csv * (2 if rerun_save else 1) + (csv // 3 if parquet else 0)


def size_problem(estimate: float, limit: float, folder: Path, what: str) -> str | None:
    """Why ``estimate`` bytes of results (``what`` they are) must not be written: above
    ``limit``, or more than ``folder``'s disk has free; ``None`` when they may."""
    if estimate > limit:
        return (f"{what}: the results would take about {human_bytes(estimate)}, above "
                f"--max-output {human_bytes(limit)}; shorten --stop, lengthen --step or raise "
                "--max-output")
    probe = folder if folder.exists() else next(
        (p for p in folder.parents if p.exists()), Path("."))
    try:
        free = shutil.disk_usage(probe).free
    except OSError:
        return None
    if estimate > free:
        return (f"the results would take about {human_bytes(estimate)} but {probe} has "
                f"{human_bytes(free)} free")
    return None
