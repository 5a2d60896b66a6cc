"""The bundle ``flexlink export DIR`` writes: FMUs, SSP, reference runs, README, manifest.

The SSP is written for one master schedule at one communication step and binds
the parameter set validated for them (:mod:`flexlink.orchestrator.parameter_sets`).
A combination without a validated set is refused, and so is a folder that holds
files the exporter did not write, unless ``force``: then the bundle is written
with an :class:`UnvalidatedExportWarning` / :class:`OverwriteWarning`.

What the exporter wrote is recorded in :data:`MANIFEST` (``sha256sum -c``
format): a file is the exporter's when it is listed there with its current
content. A later export replaces those files freely, and removes the ones it no
longer writes; anything else (a README the user edited, their own notes) is
never touched without ``force``.
"""

from __future__ import annotations

import copy
import shutil
import warnings
from collections.abc import Mapping
from pathlib import Path

from ..orchestrator.archive import file_sha256
from ..orchestrator.parameter_sets import validated_steps_text
from .readme import readme_text, readme_text_fmi3
from .references import write_reference_run
from .ssp import write_ssp

__all__ = ["MANIFEST", "ExportRefusedError", "OverwriteWarning", "UnvalidatedExportWarning",
           "write_export", "export_preset", "foreign_files"]

#: The exporter's record of what it wrote: ``<sha256>  <file name>`` per line.
MANIFEST = "flexlink-export.sha256"
#: The files an export is writing, listed before the first is written: those an
#: interrupted or killed export left half-written are its own to the next export.
PENDING = ".flexlink-export.pending"
#: The SSP package's file name.
SSP_NAME = "flexlink.ssp"


class ExportRefusedError(ValueError):
    """The export would write an unvalidated loop or touch files it did not write.

    Attributes
    ----------
    problems : list of str
        One sentence per reason.
    """

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


class UnvalidatedExportWarning(UserWarning):
    """The SSP was written (forced) for a master and step with no validated parameter set."""


class OverwriteWarning(UserWarning):
    """A file the exporter did not write was replaced (forced)."""


def _manifest(directory: Path) -> dict[str, str]:
    """File name -> SHA-256 of what a previous export wrote (empty if none)."""
    listed: dict[str, str] = {}
    try:
        text = (directory / MANIFEST).read_text()
    except OSError:
        return listed
    for line in text.splitlines():
        digest, sep, name = line.partition("  ")
        if sep and len(digest) == 64 and name and "/" not in name:
            listed[name] = digest
    return listed


def foreign_files(directory: Path) -> list[str]:
    """The entries of ``directory`` that the exporter did not write (or that changed since).

    Folders are listed with a trailing ``/``; a missing directory has none.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    ours = _manifest(directory)
    pending = _pending(directory)
    foreign = []
    for entry in sorted(directory.iterdir()):
        if entry.name in (MANIFEST, PENDING):
            continue
        plain_file = entry.is_file() and not entry.is_symlink()
        if plain_file and (entry.name in pending
                           or ours.get(entry.name) == file_sha256(entry)):
            continue
        foreign.append(entry.name + ("/" if entry.is_dir() else ""))
    return foreign


def _pending(directory: Path) -> set[str]:
    """The files an interrupted export was writing (empty if none)."""
    try:
        text = (directory / PENDING).read_text()
    except (OSError, UnicodeDecodeError):
        return set()
    return {name for name in text.splitlines() if name and "/" not in name}


def _parameter_set(master: str, step: float, force: bool, problems: list[str]):
    from flexlink.orchestrator.parameter_sets import validated_set
    from flexlink.orchestrator.schedules import SCHEDULES

    if master not in SCHEDULES:
        problems.append(f"master = {master!r}: allowed: {', '.join(SCHEDULES)}")
        return None
    chosen = validated_set(master, step)
    if chosen is None:
        text = (f"no parameter set is validated for the {master} master at step {step!r} s "
                f"(validated steps for {master}: {validated_steps_text(master)})")
        if not force:
            problems.append(text + "; choose a validated step, or pass --force to write it "
                                   "anyway")
        else:
            warnings.warn(UnvalidatedExportWarning(
                text + ": written anyway (--force); the loop may not settle on that master"),
                stacklevel=3)
    return chosen


def export_preset(directory: Path, *, master: str, controller: str, states: str,
                  plant_modes: int, sensor: str, step: float, stop: float, force: bool = False,
                  names: Mapping[str, str] | None = None, fmi: int = 2) -> dict[str, Path]:
    """The bundle of one of the paper's closed loops (``flexlink export`` and
    :func:`flexlink.export`): the preset, then :func:`write_export`.

    Parameters
    ----------
    directory : Path
    master, controller, states, plant_modes, sensor, step, stop
        The loop and the master it is for (see
        :func:`~flexlink.orchestrator.system.preset`).
    force : bool
        See :func:`write_export`.
    fmi : {2, 3}
        See :func:`write_export`.
    names : mapping, optional
        How messages name ``step`` and ``stop`` (default ``--step``, ``--stop``).

    Raises
    ------
    ConfigError
        A step or stop time that is not allowed, a preset choice that is not.
    ExportRefusedError
        See :func:`write_export`.
    """
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.system import preset
    from flexlink.orchestrator.timegrid import experiment_problems

    names = {"step": "--step", "stop": "--stop", **(names or {})}
    problems = experiment_problems(step, stop, step_name=names["step"],
                                   stop_name=names["stop"])
    if problems:
        raise ConfigError(problems)
    return write_export(directory, preset(controller, states, int(plant_modes), step, stop,
                                          sensor), master=master, force=force, fmi=fmi)


def write_export(directory: Path, scenario, fmu_paths: Mapping[str, Path] | None = None, *,
                 master: str = "jacobi", force: bool = False,
                 reference_stop: float | None = None, fmi: int = 2) -> dict[str, Path]:
    """Write flexlink's FMUs (every one of ``FMU_SPECS``), the SSP of ``scenario`` for
    ``master``, the reference runs, a README and the manifest.

    Parameters
    ----------
    directory : Path
        Destination (created).
    scenario : flexlink.orchestrator.system.SystemSpec
        The closed loop for the ``.ssp`` (e.g. from
        :func:`~flexlink.orchestrator.system.preset`); not modified.
    fmu_paths : mapping, optional
        FMU per key (default: :func:`~flexlink.fmus.build.cached_fmu`).
    master : {"jacobi", "gauss-seidel"}
        The schedule of the master the SSP is for: its parameter set at
        ``scenario.step`` is bound (with the observer's ``communication_step``).
    force : bool
        Write even without a validated set, or into a folder with files the
        exporter did not write (a file of the same name is replaced, the others kept),
        with a warning.
    reference_stop : float, optional
        Stop time of the reference runs [s] (default: each FMU's DefaultExperiment).
    fmi : {2, 3}
        The FMI standard of the FMUs. FMI 3.0: the FMUs and their reference runs, and
        no SSP package (SSP 1.0 is for FMI 2.0 FMUs, and the SSP hosts checked do not
        run FMI 3.0 ones; the README says so and lists the loop for other hosts).

    Returns
    -------
    dict
        Written files by name (``fmu:<key>``, ``ssp``, ``ref:<key>``, ``README``,
        ``manifest``).

    Raises
    ------
    ExportRefusedError
        Before anything is written, with every reason at once.
    """
    from fmpy import read_model_description

    from flexlink.fmus.build import FMU_SPECS, cached_fmu
    from flexlink.orchestrator.job import roles_of
    from flexlink.orchestrator.parameter_sets import bind_set
    from flexlink.orchestrator.system import use_kalman_observer_fmu

    directory = Path(directory)
    problems: list[str] = []
    if fmi not in (2, 3) or isinstance(fmi, bool):
        problems.append(f"fmi = {fmi!r}: allowed are 2 (FMI 2.0) and 3 (FMI 3.0)")
    if directory.exists() and not directory.is_dir():
        problems.append(f"{directory} exists and is not a folder")
    parameter_set = _parameter_set(master, scenario.step, force, problems)
    foreign = foreign_files(directory)
    if foreign and not force:
        problems.append(f"{directory} holds files flexlink export did not write (or that "
                        f"changed since): {_listing(foreign)}; export into a new or empty "
                        "folder, or pass --force (files of the same name are replaced, the "
                        "others kept)")
    if problems:
        raise ExportRefusedError(problems)

    spec = copy.deepcopy(scenario)
    bind_set(spec, roles_of(spec), parameter_set)
    use_kalman_observer_fmu(spec)  # no String to set: every SSP host sets numbers
    def built(key: str) -> Path:
        return cached_fmu(key) if fmi == 2 else cached_fmu(key, fmi=fmi)

    paths = {k: Path(fmu_paths[k]) if fmu_paths and k in fmu_paths else built(k)
             for k in FMU_SPECS}
    models = {k: read_model_description(str(p)).coSimulation.modelIdentifier
              for k, p in paths.items()}
    written = {f"fmu:{k}": directory / f"{m}.fmu" for k, m in models.items()}
    with_ssp = fmi == 2
    if with_ssp:
        written["ssp"] = directory / SSP_NAME
    written.update({f"ref:{k}": directory / f"{m}_ref.csv" for k, m in models.items()})
    written["README"] = directory / "README.md"
    names = {p.name for p in written.values()} | {
        f"{m}{suffix}" for m in models.values() for suffix in ("_in.csv", "_ref.opt")}
    replaced = sorted(set(foreign) & names)

    directory.mkdir(parents=True, exist_ok=True)
    previous = _manifest(directory)
    made: set[str] = set()  # recorded even if a later step fails: a rerun may replace them
    (directory / PENDING).write_text("".join(f"{n}\n" for n in sorted(names)))
    try:
        for key, src in paths.items():
            shutil.copyfile(src, written[f"fmu:{key}"])
            made.add(written[f"fmu:{key}"].name)
        if with_ssp:
            write_ssp(spec, paths, written["ssp"])
            made.add(SSP_NAME)
        recordings: dict = {}
        for key in paths:
            files = write_reference_run(key, paths[key], directory, stop=reference_stop,
                                        loop_fmus=paths, recordings=recordings)
            made.update(p.name for p in files.values())
        written["README"].write_text(
            readme_text(spec, models, SSP_NAME, master, parameter_set) if with_ssp
            else readme_text_fmi3(spec, models, master, parameter_set))
        made.add("README.md")
        for stale in sorted(set(previous) - names):
            target = directory / stale
            if target.is_file() and file_sha256(target) == previous[stale]:
                target.unlink()
    finally:
        kept = {n: d for n, d in previous.items() if n not in made and (directory / n).is_file()}
        kept.update({n: file_sha256(directory / n) for n in made})
        (directory / MANIFEST).write_text("".join(f"{kept[n]}  {n}\n" for n in sorted(kept)))
        unfinished = sorted(n for n in names - made if (directory / n).is_file())
        if unfinished:  # left half-written by an error or a signal: still this export's
            (directory / PENDING).write_text("".join(f"{n}\n" for n in unfinished))
        else:
            (directory / PENDING).unlink(missing_ok=True)
    for name in replaced:
        warnings.warn(OverwriteWarning(f"replaced {directory / name}, which flexlink export "
                                       "did not write (--force)"), stacklevel=2)
    written["manifest"] = directory / MANIFEST
    return written


def _listing(names: list[str], limit: int = 6) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" (+{len(names) - limit} more)" if len(names) > limit else "")
