"""A run folder read back: the signals of ``results.csv``, the system, the summary.

``flexlink cosim run`` (and every case of ``flexlink paper``) writes
``results.csv`` (``"time","instance.variable",...``), ``config.toml`` (the
system) and ``summary.json``. :class:`RunData` reads them and finds the plant,
observer and controller instances by the FMU they run, so the panels do not
depend on instance names.
"""

from __future__ import annotations

import csv
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.system import SystemSpec, load_system

__all__ = ["RunData", "RunDataError", "load_run"]


class RunDataError(ValueError):
    """A run folder that cannot be drawn (no results, unreadable files)."""


@dataclass
class RunData:
    """The signals and description of one run.

    Attributes
    ----------
    path : Path
        The run folder.
    time : numpy.ndarray
        Communication points [s].
    signals : dict
        ``instance.variable`` -> values at ``time``.
    roles : dict
        ``plant``, ``observer``, ``controller`` -> instance name (those present).
    spec : SystemSpec or None
        The system of ``config.toml`` (``None`` without one).
    summary : dict
        ``summary.json`` (empty without one).
    """

    path: Path
    time: np.ndarray
    signals: dict[str, np.ndarray]
    roles: dict[str, str]
    spec: SystemSpec | None = None
    summary: dict = field(default_factory=dict)

    def has(self, role: str, variable: str) -> bool:
        """Whether the run has ``variable`` of the instance playing ``role``."""
        name = self.roles.get(role)
        return name is not None and f"{name}.{variable}" in self.signals

    def signal(self, role: str, variable: str) -> np.ndarray:
        """The values of ``variable`` of the instance playing ``role``.

        Raises
        ------
        KeyError
            If the run has no such signal.
        """
        if not self.has(role, variable):
            raise KeyError(f"{self.path}: no {role} output {variable!r} in results.csv")
        return self.signals[f"{self.roles[role]}.{variable}"]

    def parameter(self, role: str, name: str):
        """A parameter of the instance playing ``role``: as set in ``config.toml``, else
        the FMU's default (its variable table); ``None`` when neither is known."""
        if self.spec is None or role not in self.roles:
            return None
        instance = self.spec.instances[self.roles[role]]
        if name in instance.parameters:
            return instance.parameters[name]
        from flexlink.fmus.build import FMU_SPECS

        fmu = FMU_SPECS.get(instance.fmu)
        if fmu is None:
            return None
        for variable in fmu.slave_class().VARIABLES:
            if variable.name == name and variable.causality == "parameter":
                return variable.start
        return None

    @property
    def theta_d(self) -> float | None:
        """The hub-angle set-point [rad]: the summary's, else the controller's parameter."""
        value = self.summary.get("theta_d")
        if value is None:
            value = self.parameter("controller", "theta_d")
        return None if value is None else float(value)

    @property
    def controller(self) -> str | None:
        """The controller FMU (``csmc``, ``fsmc``), if known."""
        if self.spec is None or "controller" not in self.roles:
            return None
        return self.spec.instances[self.roles["controller"]].fmu

    @property
    def states(self) -> str | None:
        """``observer`` when the controller reads the observer's estimates, ``true`` when
        it reads the plant's states, ``None`` when unknown."""
        if self.spec is None or "controller" not in self.roles:
            return None
        sources = {c.source_instance for c in self.spec.connections
                   if c.target_instance == self.roles["controller"]}
        if self.roles.get("observer") in sources:
            return "observer"
        if self.roles.get("plant") in sources:
            return "true"
        return None

    @property
    def plant_modes(self) -> int | None:
        """Elastic modes of the plant (the FMU's default 2 when not set)."""
        if self.spec is None or "plant" not in self.roles:
            return None
        return int(self.spec.instances[self.roles["plant"]].parameters.get("n_modes", 2))

    @property
    def status(self) -> str:
        """The summary's status (``complete``, ``failed``, ...), ``unknown`` without one."""
        return str(self.summary.get("status", "unknown"))

    def describe(self) -> str:
        """A short label: ``FSMC, observer, 2 modes``."""
        parts = [(self.controller or "controller?").upper(),
                 {"observer": "observer", "true": "true states"}.get(self.states or "",
                                                                     "states?")]
        if self.plant_modes is not None:
            parts.append(f"{self.plant_modes} mode{'s' if self.plant_modes != 1 else ''}")
        return ", ".join(parts)


def _read_results(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    try:
        with open(path, newline="") as fh:
            header = next(csv.reader(fh), None)
            if not header or header[0] != "time":
                raise RunDataError(f"{path}: not a flexlink results file (the first column "
                                   f"must be \"time\", got {header[:1] if header else 'nothing'})")
            try:
                with warnings.catch_warnings():  # no rows is reported below, not warned
                    warnings.simplefilter("ignore", UserWarning)
                    data = np.loadtxt(fh, delimiter=",", ndmin=2)
            except ValueError as exc:
                raise RunDataError(f"{path}: unreadable row ({exc})") from None
    except OSError as exc:
        raise RunDataError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise RunDataError(f"{path}: not a flexlink results file (not CSV text: {exc})") from None
    if data.size == 0:
        raise RunDataError(f"{path}: holds no communication point (the run stopped before "
                           "its first one; see summary.json)")
    if data.shape[1] != len(header):
        raise RunDataError(f"{path}: {data.shape[1]} values per row for {len(header)} columns")
    return data[:, 0], {name: data[:, i] for i, name in enumerate(header) if i}


def load_run(run_dir: Path) -> RunData:
    """Read a run folder.

    Parameters
    ----------
    run_dir : Path
        A folder written by ``flexlink cosim run`` (or one case of ``flexlink paper``).

    Raises
    ------
    RunDataError
        If the folder or its ``results.csv`` is missing, empty or unreadable, or its
        ``config.toml`` / ``summary.json`` is invalid, naming the file and the reason.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDataError(f"RUN_DIR {str(run_dir)!r}: not a folder")
    results = run_dir / "results.csv"
    if not results.is_file():
        raise RunDataError(f"RUN_DIR {str(run_dir)!r}: no results.csv there (is it a run "
                           "folder written by 'flexlink cosim run'?)")
    time, signals = _read_results(results)
    spec = None
    if (run_dir / "config.toml").is_file():
        try:
            spec = load_system(run_dir / "config.toml")
        except ConfigError as exc:
            raise RunDataError(f"{run_dir / 'config.toml'}: {exc}") from None
    summary: dict = {}
    if (run_dir / "summary.json").is_file():
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
        except (OSError, ValueError) as exc:
            raise RunDataError(f"{run_dir / 'summary.json'}: unreadable ({exc})") from None
    roles = roles_of(spec) if spec is not None else _roles_from_columns(signals)
    return RunData(run_dir, time, signals, roles, spec, summary)


def _roles_from_columns(signals: dict[str, np.ndarray]) -> dict[str, str]:
    """Without a config.toml: the instances named by what they output."""
    by_output = {"theta": "plant", "theta_hat": "observer", "tau": "controller"}
    roles: dict[str, str] = {}
    for column in signals:
        instance, _, variable = column.partition(".")
        if variable in by_output:
            roles.setdefault(by_output[variable], instance)
    return roles
