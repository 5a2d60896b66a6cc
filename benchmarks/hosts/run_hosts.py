"""Run flexlink's six FMUs through fmusim and the FMU Compliance Checker, as any FMU.

Run: ``python benchmarks/hosts/run_hosts.py --hosts HOSTS [--fmi 2|3] [--host NAME]
[--fmus DIR] [--ref-dir DIR] [--work DIR] [--json FILE]``, with ``HOSTS`` the folder
``build_hosts.sh`` built (``bin/fmusim``, ``bin/fmuCheck.linux64``). Exit status 0 when
every run passes.

Both standards by default: the six FMI 2.0 FMUs through both hosts, the six FMI 3.0
FMUs through fmusim (the checker reads FMI 1.0 and 2.0 only; :data:`STANDARDS`).
``--fmi`` (repeatable) runs one standard; ``--fmus`` names a folder of six FMUs of one
standard, read from their model descriptions.

Each FMU (built by ``flexlink fmus build --fmi N`` unless ``--fmus`` names a folder of
them) runs through each host with its ``<Model>_in.csv`` and the start, stop and step of
``<Model>_ref.opt`` (``tests/golden/`` by default, the layout ``flexlink export`` writes
too), in an environment with nothing about Python: ``PATH`` is a login shell's
(:data:`SYSTEM_PATH`: no virtualenv's or pyenv's ``bin``, so the first ``python3`` on it
is the system's, not the FMU's Python), ``HOME`` and ``TMPDIR`` a scratch folder, no
``LD_PRELOAD``, ``PYTHONPATH``, ``PYTHONHOME``, ``VIRTUAL_ENV`` or ``FLEXLINK_*``: the
FMU finds the Python it was built with by itself. The FMI 3.0 FMUs run with the FMI 2.0
references (the FMI 3.0 export writes byte-identical ones) and fmusim's same options: it
takes the standard from the model description.

Both hosts follow the cross-check convention of the references: inputs of ``t_k`` set,
``doStep(t_k, h)``, outputs recorded as row ``t_(k+1)``. A run passes when the host exits
0, its log has no error, the result has the reference's rows and outputs, and every
output is within ``RelTol`` times its peak: ``max |y - ref| <= RelTol * max |ref|``, the
criterion of ``tests/test_golden.py``.

Printed: one row per FMU, standard and host (exit status, errors and warnings in the log, the
output closest to its tolerance, verdict), then the deviation of every output.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "golden"
#: FMU key (``flexlink fmus build`` names) -> model identifier.
MODELS = {"plant": "FlexlinkPlant", "csmc": "FlexlinkCsmc", "fsmc": "FlexlinkFsmc",
          "observer": "FlexlinkObserver", "kalman_observer": "FlexlinkKalmanObserver",
          "encoder": "FlexlinkEncoder"}
#: Host name -> its executable under the hosts folder.
HOSTS = {"fmusim": "bin/fmusim", "fmuCheck": "bin/fmuCheck.linux64"}
#: FMI standard (major version) -> the hosts that run it.
STANDARDS = {2: ("fmusim", "fmuCheck"), 3: ("fmusim",)}
#: Rows must sit on the reference's grid this closely (fmuCheck adds h at every step).
TIME_TOLERANCE = 1e-9
RUN_TIMEOUT = 600
#: A login shell's PATH (Debian's /etc/profile for users). An embedded Python that is not
#: told its home looks for its standard library beside the first ``python3`` on PATH.
SYSTEM_PATH = "/usr/local/bin:/usr/bin:/bin"


@dataclass(frozen=True)
class Experiment:
    """A reference run's ``_ref.opt``."""

    start: float
    stop: float
    step: float
    rel_tol: float


@dataclass
class OutputDeviation:
    """One output of one run against the reference."""

    name: str
    max_abs: float            # max |y - ref|
    peak: float               # max |ref|
    of_tolerance: float       # max_abs / (rel_tol * peak): <= 1 passes

    @property
    def of_peak(self) -> float:
        if self.peak > 0:
            return self.max_abs / self.peak
        return 0.0 if self.max_abs == 0 else math.inf


@dataclass
class HostRun:
    """One FMU through one host."""

    fmu: str
    host: str
    exit_status: int | None
    errors: int
    warnings: int
    first_error: str = ""
    problems: list[str] = field(default_factory=list)
    outputs: list[OutputDeviation] = field(default_factory=list)
    log: str = ""
    fmi: int = 2

    @property
    def passed(self) -> bool:
        return (self.exit_status == 0 and self.errors == 0 and not self.problems
                and all(o.of_tolerance <= 1.0 for o in self.outputs))

    def worst(self) -> OutputDeviation | None:
        return max(self.outputs, key=lambda o: o.of_tolerance, default=None)


def read_experiment(path: Path) -> Experiment:
    """``StartTime``, ``StopTime``, ``StepSize``, ``RelTol`` of a ``_ref.opt`` file."""
    values: dict[str, float] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition(",")
        if not sep:
            raise ValueError(f"{path}:{number}: expected 'Key, value', got {line!r}")
        values[key.strip()] = float(value)
    missing = [k for k in ("StartTime", "StopTime", "StepSize", "RelTol") if k not in values]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}")
    return Experiment(values["StartTime"], values["StopTime"], values["StepSize"], values["RelTol"])


def read_table(path: Path) -> tuple[list[str], list[list[float]]]:
    """The column names and rows of a cross-check CSV (quoted names, numbers)."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        names = [n.strip() for n in next(reader)]
        rows = [[float(x) for x in row] for row in reader if row]
    return names, rows


def clean_environment(scratch: Path) -> dict[str, str]:
    """What a host is started with: :data:`SYSTEM_PATH` and a scratch home."""
    scratch.mkdir(parents=True, exist_ok=True)
    return {"PATH": SYSTEM_PATH, "HOME": str(scratch), "TMPDIR": str(scratch), "LC_ALL": "C"}


def host_command(host: str, exe: Path, fmu: Path, inputs: Path, result: Path, log: Path,
                 experiment: Experiment, scratch: Path) -> list[str]:
    """The command line that runs ``fmu`` as a co-simulation through ``host``."""
    if host == "fmusim":
        return [str(exe), "--interface-type", "cs", "--logging-on", "--log-file", str(log),
                "--input-file", str(inputs), "--output-file", str(result),
                "--start-time", repr(experiment.start), "--stop-time", repr(experiment.stop),
                "--output-interval", repr(experiment.step), str(fmu)]
    if host == "fmuCheck":
        # -n 0: a row at every step; -l 3: errors and warnings (the FMU's too) in the log.
        unzip = scratch / f"unzip-{fmu.stem}"
        unzip.mkdir(parents=True, exist_ok=True)
        return [str(exe), "-k", "cs", "-h", repr(experiment.step), "-s", repr(experiment.stop),
                "-n", "0", "-l", "3", "-i", str(inputs), "-o", str(result), "-e", str(log),
                "-z", str(unzip), str(fmu)]
    raise ValueError(f"host = {host!r}: must be one of {', '.join(HOSTS)}")


#: A message's level: fmusim prefixes the FMU's messages with ``[Error]``; the checker
#: its own with ``[ERROR][FMUCHK]`` and the FMU's with ``[FMU][...][FMU status:Error]``.
_LEVEL = {
    "fmusim": re.compile(r"^\[(Error|Fatal|Warning)\]"),
    "fmuCheck": re.compile(r"^\s*\[(?:(ERROR|FATAL|WARNING)\]"
                           r"|FMU\].*\[FMU status:(Error|Fatal|Warning)\])"),
}


def count_log(host: str, text: str) -> tuple[int, int, str]:
    """Errors (fatal included) and warnings in a host's log, and the first error line."""
    errors = warnings = 0
    first_error = ""
    for line in text.splitlines():
        match = _LEVEL[host].match(line)
        if not match:
            continue
        level = (match.group(1) or match.group(match.lastindex)).lower()
        if level == "warning":
            warnings += 1
        else:
            errors += 1
            first_error = first_error or line.strip()
    return errors, warnings, first_error


def compare(reference: Path, result: Path, experiment: Experiment
            ) -> tuple[list[OutputDeviation], list[str]]:
    """Every output of ``result`` against ``reference``: deviations and what is amiss."""
    ref_names, ref_rows = read_table(reference)
    try:
        names, rows = read_table(result)
    except (OSError, StopIteration, ValueError) as exc:
        return [], [f"no result to compare ({exc.__class__.__name__}: {exc})"]
    problems: list[str] = []
    if len(rows) != len(ref_rows):
        problems.append(f"{len(rows)} rows, the reference has {len(ref_rows)}")
    n = min(len(rows), len(ref_rows))
    time_column = names.index("time") if "time" in names else None
    if time_column is None:
        problems.append("no 'time' column")
    else:
        late = max((abs(rows[k][time_column] - ref_rows[k][0]) for k in range(n)), default=0.0)
        if late > TIME_TOLERANCE:
            problems.append(f"rows off the reference's times by up to {late:.3g} s")
    deviations = []
    for j, name in enumerate(ref_names[1:], 1):
        if name not in names:
            problems.append(f"output {name} missing from the result")
            continue
        i = names.index(name)
        peak = max(abs(row[j]) for row in ref_rows)
        max_abs = max((abs(rows[k][i] - ref_rows[k][j]) for k in range(n)), default=math.inf)
        if math.isnan(max_abs) or any(math.isnan(rows[k][i]) for k in range(n)):
            max_abs = math.inf
        bound = experiment.rel_tol * peak
        of_tolerance = max_abs / bound if bound > 0 else (0.0 if max_abs == 0 else math.inf)
        deviations.append(OutputDeviation(name, max_abs, peak, of_tolerance))
    return deviations, problems


def fmi_standard(fmu: Path) -> int:
    """The FMI major version an FMU's model description declares (2 or 3)."""
    with zipfile.ZipFile(fmu) as archive:
        head = archive.read("modelDescription.xml")[:4096].decode(errors="replace")
    match = re.search(r'fmiVersion\s*=\s*"(\d+)', head)
    if not match or int(match.group(1)) not in STANDARDS:
        found = match.group(1) if match else "none"
        raise ValueError(f"{fmu}: fmiVersion {found}: must be one of "
                         f"{', '.join(f'{n}.0' for n in STANDARDS)}")
    return int(match.group(1))


def run_one(host: str, exe: Path, key: str, fmu: Path, ref_dir: Path, work: Path,
            fmi: int = 2) -> HostRun:
    """``fmu`` (FMI ``fmi``) through ``host`` with its reference's inputs; compared with
    the reference. Results and logs go to ``work/fmi<fmi>/<host>/<key>``."""
    if fmi not in STANDARDS:
        raise ValueError(f"fmi = {fmi!r}: must be one of {', '.join(map(str, STANDARDS))}")
    if host not in STANDARDS[fmi]:
        raise ValueError(f"host = {host!r} does not run FMI {fmi}.0 FMUs: for FMI {fmi}.0 "
                         f"use {', '.join(STANDARDS[fmi])}")
    model = MODELS[key]
    exe, fmu, ref_dir, work = (path.resolve() for path in (exe, fmu, ref_dir, work))
    experiment = read_experiment(ref_dir / f"{model}_ref.opt")
    folder = work / f"fmi{fmi}" / host / key
    folder.mkdir(parents=True, exist_ok=True)
    result, log = folder / f"{model}_out.csv", folder / f"{model}.log"
    for stale in (result, log):
        stale.unlink(missing_ok=True)
    scratch = folder / "scratch"
    command = host_command(host, exe, fmu, ref_dir / f"{model}_in.csv", result, log,
                           experiment, scratch)
    try:
        proc = subprocess.run(command, env=clean_environment(scratch), cwd=folder,
                              capture_output=True, text=True, timeout=RUN_TIMEOUT)
        exit_status: int | None = proc.returncode
        console = proc.stdout + proc.stderr
    except subprocess.TimeoutExpired:
        exit_status, console = None, f"timed out after {RUN_TIMEOUT} s"
    text = (log.read_text(errors="replace") if log.exists() else "") + console
    (folder / "console.txt").write_text(console)
    errors, warnings, first_error = count_log(host, text)
    deviations, problems = compare(ref_dir / f"{model}_ref.csv", result, experiment)
    return HostRun(key, host, exit_status, errors, warnings, first_error, problems, deviations,
                   str(log if log.exists() else folder / "console.txt"), fmi)


def build_fmus(out: Path, fmi: int = 2) -> dict[str, Path]:
    """flexlink's six FMI ``fmi`` FMUs built by ``flexlink fmus build`` into ``out``."""
    subprocess.run([sys.executable, "-m", "flexlink", "fmus", "build", "--fmi", str(fmi),
                    "--out", str(out)], check=True, capture_output=True, text=True, timeout=900)
    return {key: out / f"{model}.fmu" for key, model in MODELS.items()}


def _format_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(x)) for x in column) for column in zip(header, *rows, strict=True)]
    return "\n".join("  ".join(str(x).ljust(w) for x, w in zip(row, widths, strict=True)).rstrip()
                     for row in [header, *rows])


def summary_table(runs: list[HostRun]) -> str:
    """One row per FMU, standard and host."""
    rows = []
    for run in runs:
        worst = run.worst()
        deviation = (f"{worst.name} {worst.of_peak:.2g} of peak ({worst.of_tolerance:.2g} x tol)"
                     if worst else "-")
        if run.problems:
            deviation = "; ".join(run.problems)
        if run.first_error:
            deviation += f"; log: {run.first_error[:100]}"
        rows.append([run.fmu, f"{run.fmi}.0", run.host,
                     "timeout" if run.exit_status is None else run.exit_status,
                     run.errors, run.warnings, deviation, "pass" if run.passed else "FAIL"])
    return _format_table(["FMU", "FMI", "host", "exit", "errors", "warnings",
                          "largest deviation (max|y-ref| / max|ref|)", "verdict"], rows)


def output_table(runs: list[HostRun]) -> str:
    """Every output of every run: its deviation, of its peak and of the tolerance."""
    rows = [[run.fmu, f"{run.fmi}.0", run.host, o.name, f"{o.max_abs:.3g}", f"{o.of_peak:.3g}",
             f"{o.of_tolerance:.3g}"] for run in runs for o in run.outputs]
    return _format_table(["FMU", "FMI", "host", "output", "max|y-ref|", "of peak",
                          "of tolerance"], rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hosts", type=Path, required=True,
                        help="folder built by build_hosts.sh (bin/fmusim, bin/fmuCheck.linux64)")
    parser.add_argument("--host", action="append", choices=sorted(HOSTS),
                        help="run this host only (repeatable; default: every host of each "
                             "standard)")
    parser.add_argument("--fmi", action="append", type=int, choices=sorted(STANDARDS),
                        help="run the FMUs of this FMI standard only (repeatable; default: "
                             "2 and 3, or the standard of --fmus)")
    parser.add_argument("--fmus", type=Path, help="folder with the six .fmu files of one "
                        "standard (default: built by `flexlink fmus build --fmi N` into the "
                        "work folder)")
    parser.add_argument("--ref-dir", type=Path, default=GOLDEN,
                        help="folder with <Model>_in.csv, _ref.csv, _ref.opt "
                             "(default: tests/golden)")
    parser.add_argument("--work", type=Path, help="folder for results and logs (default: a new "
                        "temporary folder, kept)")
    parser.add_argument("--json", type=Path, help="also write the runs as JSON to this file")
    args = parser.parse_args(argv)
    # Each host runs in its own working folder: every path it gets is absolute.
    for name in ("hosts", "fmus", "ref_dir", "work"):
        if getattr(args, name) is not None:
            setattr(args, name, getattr(args, name).resolve())

    hosts = args.host or list(HOSTS)
    executables = {host: args.hosts / HOSTS[host] for host in hosts}
    for host, exe in executables.items():
        if not os.access(exe, os.X_OK):
            parser.error(f"--hosts {args.hosts}: no executable {HOSTS[host]} for {host} "
                         "(build it with benchmarks/hosts/build_hosts.sh)")
    work = args.work or Path(tempfile.mkdtemp(prefix="flexlink-hosts-"))
    work.mkdir(parents=True, exist_ok=True)
    fmus: dict[int, dict[str, Path]] = {}
    if args.fmus:
        given = {key: args.fmus / f"{model}.fmu" for key, model in MODELS.items()}
        missing = [str(path) for path in given.values() if not path.is_file()]
        if missing:
            parser.error(f"--fmus {args.fmus}: missing {', '.join(missing)}")
        try:
            found = {fmi_standard(path) for path in given.values()}
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
            parser.error(f"--fmus {args.fmus}: {exc}")
        if len(found) != 1:
            parser.error(f"--fmus {args.fmus}: FMUs of FMI {' and '.join(map(str, sorted(found)))}"
                         ".0 mixed: one standard a folder")
        standard = found.pop()
        if args.fmi and set(args.fmi) != {standard}:
            parser.error(f"--fmi {' '.join(map(str, args.fmi))}: the FMUs of --fmus "
                         f"{args.fmus} are FMI {standard}.0")
        standards = [standard]
    else:
        standards = list(dict.fromkeys(args.fmi or list(STANDARDS)))
    plan = [(standard, host) for standard in standards for host in hosts
            if host in STANDARDS[standard]]
    if not plan:
        parser.error(f"--host {' '.join(hosts)} runs no FMI "
                     f"{' or '.join(f'{n}.0' for n in standards)} FMU (hosts by standard: "
                     + "; ".join(f"{n}.0: {', '.join(h)}" for n, h in STANDARDS.items()) + ")")
    for standard in dict.fromkeys(s for s, _ in plan):
        fmus[standard] = given if args.fmus else build_fmus(work / f"fmus{standard}", standard)

    for host, exe in executables.items():
        flag = "--version" if host == "fmusim" else "-v"
        version = subprocess.run([str(exe), flag], capture_output=True, text=True, timeout=60)
        print(f"{host}: {(version.stdout + version.stderr).strip().splitlines()[0]}")
    env = clean_environment(work / "scratch")
    print(f"environment of the hosts: PATH={env['PATH']}, HOME and TMPDIR a scratch folder, "
          "LC_ALL=C; nothing else")
    runs = [run_one(host, executables[host], key, fmus[standard][key], args.ref_dir, work,
                    standard)
            for standard in fmus for key in MODELS for host in hosts
            if (standard, host) in plan]
    print(summary_table(runs))
    print()
    print(output_table(runs))
    print(f"\n{sum(r.passed for r in runs)} of {len(runs)} runs pass; logs and results in {work}")
    if args.json:
        args.json.write_text(json.dumps(
            [{**asdict(r), "passed": r.passed} for r in runs], indent=1, allow_nan=True))
    return 0 if all(r.passed for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
