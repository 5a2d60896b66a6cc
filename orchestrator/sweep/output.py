"""A sweep's folder: ``sweep.csv``, ``sweep.json`` and the kept run folders, as a unit.

Like a run folder (:mod:`~flexlink.orchestrator.run_folder`, whose lock and
atomic swap it uses), the sweep writes into a sibling staging folder and puts it
in place of ``--out`` when it ends, complete or stopped by a signal: ``--out``
holds the previous sweep or the new one whole. Rows are appended to the staging
``sweep.csv`` (flushed) as points finish; at the end the file is rewritten in
point order and ``sweep.json`` (the spec, its hash, the environment, the totals)
is written last.

``sweep.csv`` has one row per point: ``point`` (its index in the spec), the
point's values (one column per axis), every summary metric of the run
(:data:`METRIC_COLUMNS`; the estimation errors per state), ``status``,
``error``, ``wall_time`` (the worker's seconds for the point) and ``worker``.
Numbers are written with ``repr`` (every float round-trips exactly), a missing
value as an empty field.

``--resume`` reads the rows of the previous sweep in ``--out`` (and of a sweep
that was killed before its swap, from its staging folder) when its spec hash is
the same; rows of points that ran (``complete`` or ``failed``) are carried over
with their run folders (hard links), the others run again.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..metrics import ESTIMATED_STATES
from ..run_folder import RunFolder
from .spec import SCENARIO_AXES

#: Axes whose values are words, read back as text (``states = true`` is the word, as
#: ``--grid states=true`` reads it, not a boolean).
_WORD_AXES = frozenset(name for name, allowed in SCENARIO_AXES.items()
                       if isinstance(allowed, tuple) and name != "plant_modes")

__all__ = ["SweepFolder", "PointRow", "METRIC_COLUMNS", "TAIL_COLUMNS", "sweep_columns",
           "read_rows", "FINISHED", "default_run_name"]

#: The summary's metrics, in ``sweep.csv`` order (``max_abs_estimation_error.<state>``
#: for each estimated state).
METRIC_COLUMNS = (
    "settling_time", "overshoot", "max_abs_tip_deflection", "max_abs_torque",
    "rms_torque_at_rest", "rms_tip_deflection_at_rest",
    *(f"max_abs_estimation_error.{s}" for s in ESTIMATED_STATES.values()),
    "final_time", "theta_d", "step", "stop", "master", "startup_time", "loop_time",
)
TAIL_COLUMNS = ("status", "error", "wall_time", "worker")
#: Statuses of a point that ran to its end (a resumed sweep does not run it again).
FINISHED = ("complete", "failed")


def sweep_columns(axes: Sequence[str]) -> list[str]:
    """The header of ``sweep.csv`` for these axis names."""
    return ["point", *axes, *METRIC_COLUMNS, *TAIL_COLUMNS]


@dataclass
class PointRow:
    """One row of ``sweep.csv``.

    Attributes
    ----------
    index : int
        The point's index in the spec.
    values : dict
        ``{axis name: value}``.
    metrics : dict
        ``{column of METRIC_COLUMNS: value}`` (``None`` when missing).
    status : str
        ``complete``, ``failed`` (an FMU failed: the run's error) or ``error``
        (the point could not run).
    error : str or None
    wall_time : float or None
    worker : str or None
    run_dir : Path or None
        The point's run folder, when kept (``<out>/runs/point-NNNN``).
    resumed : bool
        Carried over from the previous sweep by ``--resume``.
    """

    index: int
    values: dict[str, Any]
    metrics: dict[str, Any] = field(default_factory=dict)
    status: str = "error"
    error: str | None = None
    wall_time: float | None = None
    worker: str | None = None
    run_dir: Path | None = None
    resumed: bool = False

    @classmethod
    def from_summary(cls, index: int, values: dict[str, Any], summary: dict | None,
                     status: str, error: str | None, wall_time: float | None,
                     worker: str | None) -> PointRow:
        metrics = dict.fromkeys(METRIC_COLUMNS)
        if summary is not None:
            errors = summary.get("max_abs_estimation_error") or {}
            for column in METRIC_COLUMNS:
                head, _, state = column.partition(".")
                metrics[column] = errors.get(state) if state else summary.get(column)
        return cls(index, dict(values), metrics, status, error, wall_time, worker)

    def cells(self, axes: Sequence[str]) -> list[str]:
        """The row as ``sweep.csv`` writes it."""
        return [str(self.index), *(_cell(self.values.get(a)) for a in axes),
                *(_cell(self.metrics.get(c)) for c in METRIC_COLUMNS),
                self.status, _cell(self.error), _cell(self.wall_time), _cell(self.worker)]

    def as_dict(self) -> dict[str, Any]:
        """Every column by name (values as Python objects)."""
        return {"point": self.index, **self.values, **self.metrics, "status": self.status,
                "error": self.error, "wall_time": self.wall_time, "worker": self.worker}


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(text: str) -> Any:
    """A cell back as a number where it is one."""
    if text == "":
        return None
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text, text)


def read_rows(path: Path, axes: Sequence[str]) -> dict[int, PointRow]:
    """The rows of a ``sweep.csv`` with this header, by point (a cut last line is
    dropped: a killed sweep's file ends where it was flushed).

    Raises
    ------
    ConfigError
        If the header is another sweep's.
    """
    text = path.read_text(errors="replace")
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    reader = csv.reader(io.StringIO("".join(lines)))
    header = next(reader, None)
    expected = sweep_columns(axes)
    if header != expected:
        raise ConfigError(f"--resume: {path} has the columns of another sweep")
    rows: dict[int, PointRow] = {}
    n_axes = len(axes)
    for cells in reader:
        if len(cells) != len(expected):
            continue
        try:
            index = int(cells[0])
        except ValueError:
            continue
        values = {a: c if a in _WORD_AXES else _parse(c)
                  for a, c in zip(axes, cells[1:1 + n_axes], strict=True)}
        metric_cells = cells[1 + n_axes:1 + n_axes + len(METRIC_COLUMNS)]
        metrics = {c: _parse(v) for c, v in zip(METRIC_COLUMNS, metric_cells, strict=True)}
        status, error, wall, worker = cells[-len(TAIL_COLUMNS):]
        rows[index] = PointRow(index, values, metrics, status, error or None, _parse(wall),
                               worker or None, resumed=True)
    return rows


class SweepFolder:
    """The output folder of one sweep, written as a unit.

    Parameters
    ----------
    out : Path
        ``--out``.
    axes : sequence of str
        The axis names (the value columns).
    spec_hash : str
        The sweep's :attr:`~flexlink.orchestrator.sweep.spec.SweepSpec.spec_hash`.
    run_name : callable, optional
        The name of a point's kept run folder below ``runs/``, from its index and
        values (default ``point-NNNN``); it must give each point its own name, the
        same in every session (resume finds the folders by it).
    """

    def __init__(self, out: Path, axes: Sequence[str], spec_hash: str,
                 run_name: Callable[[int, dict[str, Any]], str] | None = None) -> None:
        self.folder = RunFolder(Path(out))
        self.out = self.folder.out  # a link's target: the staging and holding are beside it
        self._name = run_name or default_run_name
        self.axes = list(axes)
        self.spec_hash = spec_hash
        self.staging: Path | None = None
        self._salvaged: dict[int, PointRow] = {}
        self._salvaged_from: dict[int, Path] = {}
        self._resume = False
        self._fh = None
        self.rows: dict[int, PointRow] = {}

    # ---------------------------------------------------------------- start
    def open(self, resume: bool = False) -> dict[int, PointRow]:
        """Lock ``--out`` and make the staging folder; with ``resume``, the rows that
        need not run again (carried over into the new folder).

        Raises
        ------
        ConfigError
            ``--out`` is in use, cannot be written, or holds another sweep (with
            ``resume``).
        """
        self._resume = resume
        if resume:
            self._check_previous_spec()  # a refused --resume touches nothing
        try:
            self.staging = self.folder.acquire(salvage=self._salvage if resume else None)
        except OSError as exc:
            raise ConfigError(f"--out {str(self.out)!r}: cannot be written "
                              f"({exc.strerror or exc})") from None
        carried: dict[int, PointRow] = {}
        try:
            if resume:
                carried = self._previous()
            (self.staging / "runs").mkdir()
            self._fh = open(self.staging / "sweep.csv", "w", newline="")
            self._writer = csv.writer(self._fh)
            self._writer.writerow(sweep_columns(self.axes))
            for index in sorted(carried):
                self._carry(carried[index])
            self._fh.flush()
            self._write_json({"status": "running", "spec_hash": self.spec_hash})
        except BaseException:
            self.abandon()
            raise
        return carried

    def _salvage(self, debris: Path) -> None:
        """Rows (and run folders) of a sweep killed before its swap."""
        try:
            if json.loads((debris / "sweep.json").read_text()).get("spec_hash") != \
                    self.spec_hash:
                return
            found = read_rows(debris / "sweep.csv", self.axes)
        except (OSError, ValueError, ConfigError):
            return
        for index, row in found.items():
            if row.status in FINISHED:
                self._salvaged[index] = row
                self._salvaged_from[index] = debris
        # Hard links keep the run folders once the debris is removed.
        holding = self._holding
        for index, row in found.items():
            name = self._name(index, row.values)
            source = debris / "runs" / name
            if index in self._salvaged and source.is_dir():
                _link_tree(source, holding / "runs" / name)
                self._salvaged_from[index] = holding

    def _check_previous_spec(self) -> bool:
        """Whether ``--out`` holds a sweep (of this spec: another one is refused)."""
        summary = self.out / "sweep.json"
        if not summary.is_file():
            return False
        try:
            previous = json.loads(summary.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"--resume: {summary} cannot be read") from None
        if not isinstance(previous, dict) or previous.get("spec_hash") != self.spec_hash:
            found = previous.get("spec_hash") if isinstance(previous, dict) else None
            raise ConfigError(
                f"--resume: {self.out} holds another sweep (spec hash "
                f"{str(found)[:12]}, this one {self.spec_hash[:12]}); "
                "choose another --out or drop --resume")
        return True

    def _previous(self) -> dict[int, PointRow]:
        rows: dict[int, PointRow] = {}
        sources: dict[int, Path] = {}
        if self._check_previous_spec():
            for index, row in read_rows(self.out / "sweep.csv", self.axes).items():
                if row.status in FINISHED:
                    rows[index] = row
                    sources[index] = self.out
        for index, row in self._salvaged.items():
            rows.setdefault(index, row)
            sources.setdefault(index, self._salvaged_from[index])
        self._sources = sources
        return rows

    def _carry(self, row: PointRow) -> None:
        name = self._name(row.index, row.values)
        source = self._sources[row.index] / "runs" / name
        if source.is_dir():
            _link_tree(source, self.staging / "runs" / name)
            row.run_dir = self.out / "runs" / name
        self.add(row)

    # ------------------------------------------------------------- rows
    def add(self, row: PointRow, files: dict[str, bytes] | None = None) -> None:
        """Append a row (flushed) and, given its files, write the point's run folder."""
        if files:
            name = self._name(row.index, row.values)
            folder = self.staging / "runs" / name
            folder.mkdir(exist_ok=True)
            for file, data in files.items():
                (folder / file).write_bytes(data)
            row.run_dir = self.out / "runs" / name
        self._writer.writerow(row.cells(self.axes))
        self._fh.flush()
        self.rows[row.index] = row

    # ------------------------------------------------------------- end
    def commit(self, record: dict[str, Any]) -> None:
        """Rewrite ``sweep.csv`` in point order, write ``sweep.json`` (``record``, with
        the spec hash) last, and swap the folder into place."""
        self._fh.close()
        self._fh = None
        ordered = self.staging / "sweep.csv.ordered"
        with open(ordered, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(sweep_columns(self.axes))
            for index in sorted(self.rows):
                writer.writerow(self.rows[index].cells(self.axes))
        os.replace(ordered, self.staging / "sweep.csv")
        runs = self.staging / "runs"
        if not any(runs.iterdir()):
            runs.rmdir()
        self._write_json({**record, "spec_hash": self.spec_hash})
        self.folder.commit()
        self._drop_holding()

    def abandon(self) -> None:
        """Drop the staging folder; ``--out`` keeps the previous sweep."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self.folder.abandon()
        self._drop_holding()

    def release(self) -> None:
        self.folder.release()

    @property
    def _holding(self) -> Path:
        # Named as debris of this sweep's own staging folder: a killed sweep's is removed
        # by the next one.
        return self.out.parent / f".{self.out.name}.partial-{os.getpid()}.salvage"

    def _drop_holding(self) -> None:
        shutil.rmtree(self._holding, ignore_errors=True)

    def _write_json(self, record: dict[str, Any]) -> None:
        text = json.dumps(record, indent=2, allow_nan=False, default=str) + "\n"
        tmp = self.staging / "sweep.json.tmp"
        tmp.write_text(text)
        os.replace(tmp, self.staging / "sweep.json")


def default_run_name(index: int, values: dict[str, Any]) -> str:
    """``point-NNNN``: a kept run folder's name by default."""
    return f"point-{index:04d}"


def _link_tree(source: Path, target: Path) -> None:
    """Copy a folder of files by hard links (a copy where links cannot be made)."""
    target.mkdir(parents=True, exist_ok=True)
    for item in source.iterdir():
        if item.is_file():
            try:
                os.link(item, target / item.name)
            except FileExistsError:
                pass
            except OSError:
                shutil.copy2(item, target / item.name)


def finished_counts(rows: Iterable[PointRow]) -> dict[str, int]:
    """How many rows have each status."""
    counts: dict[str, int] = {}
    for row in rows:
        counts[row.status] = counts.get(row.status, 0) + 1
    return counts
