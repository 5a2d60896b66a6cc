"""Mutation testing of the numerical and control code with mutmut; prints the score per module.

    nice -n 19 python benchmarks/mutation.py [--modules physics,metrics,...] [--max-children 1]
                                             [--sample N] [--seed S] [--fresh] [--survivors]

What it does
------------
mutmut 3 names a mutant by the module its file path gives (``src/pkg/mod.py`` ->
``pkg.mod``) and matches it with the module the tests import. flexlink maps two
folders into its package (``flexlink.fmus`` = ``fmus/``, ``flexlink.orchestrator`` =
``orchestrator/``, see pyproject.toml), so the paths and the imported names differ and
mutmut would find no test for any mutant. The script therefore *stages* a copy of the
sources in the ordinary src layout (``src/flexlink/``, ``src/flexlink/fmus/``,
``src/flexlink/orchestrator/``) plus the tests under ``build/mutation/`` (the work tree
is never mutated), writes mutmut's configuration there and runs ``mutmut run`` on the
fast unit tests (``pytest -m "not fmu"``: no FMU is built; ``tests/conftest.py``
marks the tests that need one), except for the master, whose exchange is only
reachable through FMUs: its mutants run the master's own tests with FMUs (a few
seconds per mutant; ``--sample N`` tests N random mutants per module).

The score of a module is ``(killed + timeout) / (mutants - equivalent)``; mutants
listed in ``benchmarks/mutation_equivalent.txt`` (one ``name  reason`` per line) are
equivalent (no test can tell them from the original) and are left out. Every other
survivor needs a test. Mutant names carry mutmut's numbering, which follows the code:
after a change to a module, rerun and review its equivalent entries.

Results are kept in ``build/mutation/`` between runs; ``--retest-survivors`` tests
only the survivors again with the current tests (after writing a test for them);
``--fresh`` starts over.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EQUIVALENT_FILE = ROOT / "benchmarks" / "mutation_equivalent.txt"

#: module label -> source file in the repository (the staged path follows the package map)
MODULES = {
    "physics": "flexlink/physics.py",
    "nominal": "flexlink/nominal.py",
    "integrator": "fmus/plant/integrator.py",
    "plant_core": "fmus/plant/core.py",
    "sliding": "fmus/controllers/sliding.py",
    "fuzzy": "fmus/controllers/fuzzy.py",
    "observer_design": "fmus/observer/design.py",
    "luenberger": "fmus/observer/luenberger.py",
    "observer_sliding": "fmus/observer/sliding.py",
    "kalman": "fmus/observer/kalman.py",
    "encoder_core": "fmus/encoder/core.py",
    "encoder_noise": "fmus/encoder/noise.py",
    "metrics": "orchestrator/metrics.py",
    "validation": "orchestrator/validation.py",
    "master": "orchestrator/master.py",
}
#: modules whose mutants need FMU tests (run in a second, separate mutmut session)
FMU_MODULES = {"master": ["tests/orchestrator/test_master.py",
                          "tests/orchestrator/test_master_steps.py",
                          "tests/orchestrator/test_metrics.py"]}

_STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests",
           34: "skipped", 36: "timeout", -24: "timeout", 24: "timeout", 152: "timeout",
           255: "timeout", 37: "caught by type check", None: "not checked"}


def staged_path(source: str) -> str:
    """Where a repository file lands in the src layout."""
    top, _, rest = source.partition("/")
    if top in ("fmus", "orchestrator"):
        return f"src/flexlink/{top}/{rest}"
    return f"src/{source}"


def stage(work: Path, source: Path = ROOT) -> None:
    """Copy sources (src layout), tests and the study specs they read of ``source`` into
    ``work``; keep mutmut's results."""
    src = work / "src" / "flexlink"
    for target, origin in ((src, source / "flexlink"), (src / "fmus", source / "fmus"),
                           (src / "orchestrator", source / "orchestrator"),
                           (work / "tests", source / "tests"),
                           (work / "studies", source / "studies")):
        if target.exists():
            for path in target.rglob("*.py"):
                path.unlink()
        shutil.copytree(origin, target, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "fmus",
                                                      "orchestrator")
                        if origin.name == "flexlink" else
                        shutil.ignore_patterns("__pycache__", "*.pyc"))


def write_config(work: Path, modules: list[str], selection: list[str],
                 on_change: str = "rerun") -> None:
    only = ", ".join(f'"{staged_path(MODULES[m])}"' for m in modules)
    sel = ", ".join(json.dumps(s) for s in selection)
    (work / "pyproject.toml").write_text(f"""\
# Written by benchmarks/mutation.py (a staged copy; edit the script, not this file).
[tool.mutmut]
source_paths = ["src/"]
also_copy = ["studies/"]
only_mutate = [{only}]
pytest_add_cli_args = ["-p", "no:cacheprovider"]
pytest_add_cli_args_test_selection = [{sel}]
use_git_change_detection = false
on_dependency_change = "{on_change}"

[tool.pytest.ini_options]
testpaths = ["tests"]
""")


def mutmut(work: Path, args: list[str], env: dict) -> int:
    """Run mutmut in ``work`` at the lowest priority; its progress goes to ``mutmut.log``."""
    exe = Path(sys.executable).with_name("mutmut")
    cmd = [str(exe), *args]
    shown = " ".join(a for a in cmd if "__mutmut_" not in a)
    log = work / "mutmut.log"
    print(f"$ nice -n 19 {shown}  (in {work}, log {log.name})", flush=True)
    with open(log, "a") as fh:
        code = subprocess.call(cmd, cwd=work, env=env, stdout=fh, stderr=subprocess.STDOUT,
                               preexec_fn=lambda: os.nice(19))
    tail = log.read_text().replace("\r", "\n").strip().splitlines()[-1:]
    if code != 0:
        print(f"mutmut exited with {code}; last line: {tail}", flush=True)
    return code


def load_results(work: Path, module: str) -> dict[str, str]:
    meta = work / "mutants" / (staged_path(MODULES[module]) + ".meta")
    if not meta.exists():
        return {}
    data = json.loads(meta.read_text())
    return {k: _STATUS.get(v, "suspicious") for k, v in data["exit_code_by_key"].items()}


def load_equivalent() -> dict[str, str]:
    out = {}
    if EQUIVALENT_FILE.exists():
        for line in EQUIVALENT_FILE.read_text().splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                name, _, reason = line.partition(" ")
                out[name] = reason.strip()
    return out


def sample_names(work: Path, module: str, size: int, seed: int) -> list[str]:
    """``size`` mutant names of ``module``, the same for the same code and seed."""
    keys = sorted(load_results(work, module))
    return sorted(random.Random(f"{seed}-{module}").sample(keys, min(size, len(keys))))


def report(work: Path, modules: list[str], show_survivors: bool, sample: int = 0,
           seed: int = 0) -> float:
    equivalent = load_equivalent()
    rows, total_killed, total_considered = [], 0, 0
    survivors = []
    for module in modules:
        results = {k: v for k, v in load_results(work, module).items() if v != "not checked"}
        if sample:
            chosen = set(sample_names(work, module, sample, seed))
            results = {k: v for k, v in results.items() if k in chosen}
        counts = Counter(results.values())
        eq = sum(1 for k, v in results.items() if k in equivalent and v != "killed")
        killed = counts["killed"] + counts["timeout"]
        considered = len(results) - eq - counts["skipped"]
        score = 100.0 * killed / considered if considered else float("nan")
        rows.append((module, len(results), counts["killed"], counts["timeout"],
                     counts["survived"], counts["no tests"], eq, score))
        total_killed += killed
        total_considered += considered
        survivors += [k for k, v in results.items()
                      if v in ("survived", "no tests", "suspicious") and k not in equivalent]
    header = ("module", "mutants", "killed", "timeout", "survived", "no tests", "equiv.",
              "score %")
    print("\n" + "  ".join(f"{h:>16}" if i == 0 else f"{h:>9}" for i, h in enumerate(header)))
    for row in rows:
        print(f"{row[0]:>16}  " + "  ".join(f"{v:>9}" for v in row[1:-1]) + f"  {row[-1]:>9.1f}")
    overall = 100.0 * total_killed / total_considered if total_considered else float("nan")
    print(f"{'all':>16}  {'':>9}  overall score {overall:.1f} % "
          f"({total_killed} of {total_considered} non-equivalent mutants killed)")
    if show_survivors and survivors:
        print("\nsurvivors not listed as equivalent (mutmut show NAME in build/mutation):")
        for name in survivors:
            print("   ", name)
    return overall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", default=",".join(MODULES),
                        help=f"comma-separated, from: {', '.join(MODULES)}")
    parser.add_argument("--max-children", type=int, default=1)
    parser.add_argument("--sample", type=int, default=0,
                        help="test only N random mutants per module (0: all)")
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--fresh", action="store_true", help="forget earlier results")
    parser.add_argument("--survivors", action="store_true", help="list the survivors")
    parser.add_argument("--report-only", action="store_true", help="print the last results")
    parser.add_argument("--retest-survivors", action="store_true",
                        help="re-stage the tests and test again only the mutants that "
                             "survived (or had no test) in the kept results")
    parser.add_argument("--workdir", type=Path, default=ROOT / "build" / "mutation")
    parser.add_argument("--source", type=Path, default=ROOT,
                        help="stage another checkout (e.g. a worktree of an older commit)")
    parser.add_argument("--keep-stage", action="store_true",
                        help="reuse the staged sources and tests of an earlier run")
    args = parser.parse_args()
    modules = [m.strip() for m in args.modules.split(",") if m.strip()]
    unknown = sorted(set(modules) - set(MODULES))
    if unknown:
        parser.error(f"unknown module(s) {unknown}: allowed are {', '.join(MODULES)}")
    plain = [m for m in modules if m not in FMU_MODULES]
    with_fmus = [m for m in modules if m in FMU_MODULES]
    if args.report_only:
        if plain:
            report(args.workdir / "unit", plain, args.survivors, args.sample, args.seed)
        if with_fmus:
            report(args.workdir / "fmu", with_fmus, args.survivors, args.sample, args.seed)
        return 0
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MUTANT_UNDER_TEST")}
    sessions = []
    if plain:
        sessions.append(("unit", plain, ["tests", "-m", "not fmu"], args.sample))
    for module in with_fmus:
        sessions.append(("fmu", [module], FMU_MODULES[module], args.sample))
    for name, mods, selection, sample in sessions:
        work = args.workdir / name
        if args.fresh and work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        if not args.keep_stage:
            stage(work, args.source)
            selection = [s for s in selection
                         if s.startswith("-") or (work / s.split("::")[0]).exists()
                         or s == "not fmu"]
            # retesting survivors with new tests: the code is the same, so the kills stand
            write_config(work, mods, selection,
                         "warn" if args.retest_survivors else "rerun")
        names: list[str] = []
        if args.retest_survivors:
            equivalent = load_equivalent()
            for module in mods:
                names += [k for k, v in load_results(work, module).items()
                          if v in ("survived", "no tests", "suspicious")
                          and k not in equivalent]
            if not names:
                continue
        elif sample:
            # Generate the mutants (and the stats) once, then test a random sample.
            if not all(load_results(work, m) for m in mods):
                # mutmut generates the mutants (and the stats) first, then finds no mutant
                # by this name and stops: the names to sample from are then known
                mutmut(work, ["run", "--max-children", "1", "generate-only-no-such-mutant"], env)
            for module in mods:
                names += sample_names(work, module, sample, args.seed)
        mutmut(work, ["run", "--max-children", str(args.max_children), *names], env)
    if plain:
        report(args.workdir / "unit", plain, args.survivors, args.sample, args.seed)
    if with_fmus:
        report(args.workdir / "fmu", with_fmus, args.survivors, args.sample, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
