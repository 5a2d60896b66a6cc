"""``report.md`` (and ``report.json``, the same rows as data) of ``flexlink paper``."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from .cases import PAPER_INITIAL_ESTIMATE, Case, CaseRun
from .claims import CONVERGENCE_BAND, Row
from .figures import PAPER_FIGURES
from .run_data import RunData

__all__ = ["write_report", "format_value", "format_deviation", "robustness_section",
           "ROBUSTNESS_FOLDER"]

#: Where the report looks for a robustness map (``flexlink robustness --out
#: OUT/robustness``) to quote.
ROBUSTNESS_FOLDER = "robustness"


def format_value(value: float | None, unit: str) -> str:
    """A value as the report prints it: 4 significant digits and the unit."""
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.4g}"
    return text if unit == "ratio" else f"{text} {unit}"


def format_deviation(deviation: float | None) -> str:
    """A relative deviation in per cent, signed."""
    return "n/a" if deviation is None else f"{100 * deviation:+.1f} %"


def _version() -> str:
    try:
        return version("flexlink")
    except PackageNotFoundError:
        return "unknown"


_DIFFERENCES = (
    "**Observer.** The paper's sliding-mode observer (eq. 29-39) does not converge as "
    "published (its gain places the poles only with a sign slip in the linearisation) and "
    "the loop on it diverges; flexlink's default observer is a discrete-time Luenberger "
    "observer in current-estimator form on the one-mode design model, with a start-up "
    "stage of fast error poles until the controller switches on at 0.02 s and robust "
    "poles after it (`observer.kind = \"luenberger\"`, README, \"The observer\"). The "
    "paper's observer is there as `kind = \"sliding-mode\"`; `kind = \"kalman\"` (on the "
    "test-bed model) reproduces the true-state loop.",
    "**Fuzzy breakpoints.** Figs. 2-3 give the membership functions only as drawings; "
    "flexlink's eta-FIS breakpoints were fitted on the one-mode loop (true states) to the "
    "paper's FSMC figures, so those rows agree by construction. The alpha-FIS serves only "
    "the V2 law (eq. 23-27), which is off by default: as written it reduces to "
    "`kbar = alpha` and does not brake (model-facts.md).",
    "**Unprinted constants.** E = 71.70 GPa, theta_d = pi/2 rad, F3 = 12.5 (CSMC) and 7.5 "
    "(FSMC), and rho A from the radii are flexlink's choices: the paper prints none of "
    "them, and these are the values that reproduce its one-mode figures "
    "(the project's model notes, model-facts.md).",
    "**Two-mode plant.** The paper's two-mode figures (14.4 / 3.36 mm, 305 / 71 N m) are "
    "not reproduced; what the paper's two-mode model does differently is not known.",
    "**Figures.** The text of the paper available to the project lost the captions of "
    "Figs. 6-10; Figs. 6-8 are assigned from the text (\"q21dot has the slowest "
    "convergence rate ... (see Figs. 6 and 8)\"), so Fig. 7 shows q21 and thetadot under "
    "the FSMC. The estimate figures show the first 0.1 s and the rest of the run on their "
    "own scales.",
)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _relative(path: Path, base: Path) -> str:
    try:
        return str(Path(path).relative_to(base))
    except ValueError:
        return str(path)


def _case_table(runs: Mapping[Case, RunData], ran: Sequence[CaseRun],
                out_dir: Path) -> list[str]:
    lines = ["| case | run folder | status | 2 % settling | max \\|tip\\| | max \\|torque\\| |",
             "| --- | --- | --- | --- | --- | --- |"]
    for item in ran:
        run = runs.get(item.case)
        summary = run.summary if run is not None else {}

        def get(key, scale=1.0, unit="", s=summary):
            value = s.get(key)
            return format_value(None if value is None else scale * value, unit)

        where = f"`{_relative(item.folder, out_dir)}`" if item.folder else "none"
        lines.append(f"| {item.case.label} | {where} | {item.status} | "
                     f"{get('settling_time', unit='s')} | "
                     f"{get('max_abs_tip_deflection', 1e3, 'mm')} | "
                     f"{get('max_abs_torque', unit='N m')} |")
    return lines


def robustness_section(out_dir: Path) -> tuple[list[str], dict | None]:
    """The report's section on the paper's constants beyond the nominal link: what
    ``flexlink robustness`` maps, and the counts of the map in
    ``out_dir/robustness`` when there is one.

    Returns
    -------
    (list of str, dict or None)
        The Markdown lines, and the map's counts per design (``map.json``'s
        ``designs``; ``None`` without a readable map).
    """
    from flexlink.designs import DEFAULT_ENVELOPE

    e_low, e_high = DEFAULT_ENVELOPE.factors["youngs_modulus"]
    p_low, p_high = DEFAULT_ENVELOPE.factors["payload_mass"]
    lines = [
        "## Beyond the nominal link", "",
        "The paper's constants are exact at the nominal link only. `flexlink robustness "
        f"--out OUT/{ROBUSTNESS_FOLDER}` (OUT: this report's folder) maps them over the "
        "uncertainty "
        f"envelope, Young's modulus {e_low:g}-{e_high:g}x and payload {p_low:g}-{p_high:g}x, "
        "beside flexlink's robust design: for each loop, which points hold (complete, "
        "settled in the 2 % band, quiet at rest), their settling time, peak torque and "
        "rms torque at rest, as tables (`map.md`) and heat maps.", ""]
    folder = Path(out_dir) / ROBUSTNESS_FOLDER
    try:
        record = json.loads((folder / "map.json").read_text())
        designs = {name: counts for name, counts in record["designs"].items()
                   if isinstance(counts, dict) and {"hold", "points"} <= set(counts)}
        figures = [name for name in record.get("figures", {}).values() if isinstance(name, str)]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return lines, None
    if not designs:
        return lines, None
    counts = "; ".join(f"{name}: {c['hold']} of {c['points']} points hold"
                       for name, c in designs.items())
    settings = record.get("settings") or {}
    ran = ", ".join(f"{k} {v}" for k, v in settings.items() if v is not None)
    lines += [f"The map in [`{ROBUSTNESS_FOLDER}/map.md`]({ROBUSTNESS_FOLDER}/map.md) "
              f"({ran}): {counts}.", ""]
    for name in figures:
        lines += [f"![{name}]({ROBUSTNESS_FOLDER}/{name})", ""]
    return lines, designs


def write_report(out_dir: Path, rows: Sequence[Row], runs: Mapping[Case, RunData],
                 ran: Sequence[CaseRun], figures: Mapping[int, Path]) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.json`` into ``out_dir``.

    Parameters
    ----------
    out_dir : Path
    rows : sequence of Row
        The table (:func:`~flexlink.paper.claims.compare`).
    runs : mapping
        Case -> its run.
    ran : sequence of CaseRun
        How each case ended.
    figures : mapping
        Figure number -> PNG written (in ``out_dir``).

    Returns
    -------
    (Path, Path)
        ``report.md`` and ``report.json``.
    """
    out_dir = Path(out_dir)
    any_run = next(iter(runs.values()), None)
    settings = {
        "step": any_run.summary.get("step") if any_run else None,
        "stop": any_run.summary.get("stop") if any_run else None,
        "master": any_run.summary.get("master") if any_run else None,
        "theta_d": any_run.theta_d if any_run else None,
        "initial_estimate": PAPER_INITIAL_ESTIMATE,
    }
    estimate = ", ".join(f"{v:g}" for v in PAPER_INITIAL_ESTIMATE.values())
    lines = [
        "# The paper's results reproduced by flexlink",
        "",
        "Chalhoub, Kfoury and Bazzi, *J. Sound and Vibration* 291 (2006) 437-461, section 5, "
        f"as written by `flexlink paper` (flexlink {_version()}). The eight closed loops ran "
        f"at a communication step of {settings['step']:g} s for {settings['stop']:g} s "
        f"({settings['master']} master), theta_d = {settings['theta_d']:.6g} rad, the plant "
        f"at rest and the observer started from the paper's estimate [{estimate}]. Every "
        "number below comes from the runs' folders (`summary.json`, `results.csv`), listed "
        "here; `report.json` holds the same rows as data.",
        "",
        "## The runs",
        "",
        *_case_table(runs, ran, out_dir),
        "",
        "## The paper's numbers beside flexlink's",
        "",
        "Deviation: flexlink / paper - 1. For \"the same\" and \"no deterioration\" the paper's "
        "value is the ratio 1; the observer's convergence time is the last time an estimation "
        f"error exceeds {100 * CONVERGENCE_BAND:g} % of its largest value (the initial "
        "transient), for the slowest of the four states.",
        "",
        "| # | the paper says | paper | flexlink | deviation | flexlink run |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for number, row in enumerate(rows, 1):
        lines.append(f"| {number} | {_cell(row.claim)} | {_cell(row.paper_text)} | "
                     f"{format_value(row.value, row.unit)} | {format_deviation(row.deviation)}"
                     f" | {_cell(row.case)} |")
    lines += ["", "### What is known about each deviation", ""]
    for number, row in enumerate(rows, 1):
        lines.append(f"{number}. {row.known} *Value: {row.source}.*")
    lines += ["", "## What flexlink does differently", ""]
    lines += [f"- {item}" for item in _DIFFERENCES]
    beyond, robustness = robustness_section(out_dir)
    lines += ["", *beyond, "## Figures", ""]
    for figure in PAPER_FIGURES:
        if figure.number in figures:
            lines += [f"### Fig. {figure.number}", "", f"{figure.caption}.", "",
                      f"![Fig. {figure.number}]({figures[figure.number].name})", ""]
        else:
            lines += [f"### Fig. {figure.number}", "", "Not drawn: a run it needs is missing.",
                      ""]
    md = out_dir / "report.md"
    md.write_text("\n".join(lines))
    data = {
        "flexlink": _version(),
        "settings": settings,
        "cases": {item.case.name: {
            "label": item.case.label, "status": item.status, "error": item.error,
            "folder": _relative(item.folder, out_dir) if item.folder else None}
            for item in ran},
        "rows": [row.to_dict() for row in rows],
        "figures": {str(n): p.name for n, p in figures.items()},
        "robustness": robustness,
    }
    js = out_dir / "report.json"
    js.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return md, js
