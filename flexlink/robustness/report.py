"""The map written out: ``map.md``, ``map.json`` and one PNG heat map per metric."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..designs import ENVELOPE_PARAMETERS
from .envelope_map import METRICS, Cell, RobustnessMap, loop_label, loop_name
from .verdicts import TIP_RMS_LIMIT, TORQUE_RMS_LIMIT

__all__ = ["map_table", "heat_map", "map_files", "write_map"]


def _factor(value: float, name: str) -> str:
    return f"{value / ENVELOPE_PARAMETERS[name]:.3g}x"


def _table_cell(cell: Cell) -> str:
    """``2.79 s / 23.4 / 0.22`` (settling, peak torque, rms torque at rest) with the
    cell's mark in front; a failed point shows only whose failure it was."""
    if cell.verdict in ("failed", "not run"):
        return cell.mark
    settling = cell.values.get("settling_time")
    parts = [f"{settling:.2f} s" if settling is not None else "-"]
    for metric in ("max_abs_torque", "rms_torque_at_rest"):
        value = cell.values.get(metric)
        parts.append("n/a" if value is None else f"{value:.3g}")
    text = " / ".join(parts)
    if cell.verdict == "vibrates":
        tip = cell.values.get("rms_tip_deflection_at_rest")
        text = f"V {text} ({'n/a' if tip is None else f'{tip * 1e3:.2g}'} mm)"
    return text


def map_table(robustness: RobustnessMap) -> str:
    """``map.md``'s tables: per design, the counts and a table per loop (payload down,
    Young's modulus across)."""
    lines = ["| design | " + " | ".join(loop_label(loop) for loop in robustness.loops)
             + " | all |", "|" + " --- |" * (len(robustness.loops) + 2)]
    for design in robustness.designs:
        c = robustness.counts(design)
        per_loop = " | ".join(f"{c['per_loop_hold'][loop_name(loop)]}" for loop in robustness.loops)
        lines.append(f"| {design} | {per_loop} | {c['hold']} of {c['points']} |")
    lines.append("")
    header = ("| payload \\ E | "
              + " | ".join(_factor(e, "youngs_modulus") for e in robustness.youngs_modulus)
              + " |")
    rule = "|" + " --- |" * (len(robustness.youngs_modulus) + 1)
    for design in robustness.designs:
        c = robustness.counts(design)
        lines += [f"## {design}: {c['hold']} of {c['points']} hold", "",
                  f"{c['vibrates']} settle but vibrate; {c['unsettled']} do not settle; "
                  f"{c['failed']} failed" + (f"; {c['not run']} not run" if c["not run"] else ""),
                  ""]
        per_loop = len(robustness.youngs_modulus) * len(robustness.payload_mass)
        for loop in robustness.loops:
            held = c["per_loop_hold"][loop_name(loop)]
            lines += [f"**{loop_label(loop)}**: {held} of {per_loop} hold", "", header, rule]
            for payload, row in zip(robustness.payload_mass,
                                    robustness.loop_cells(design, loop), strict=True):
                lines.append(f"| {_factor(payload, 'payload_mass')} | "
                             + " | ".join(_table_cell(cell) for cell in row) + " |")
            lines.append("")
    return "\n".join(lines)


def _norm(values: list[float], logarithmic: bool):
    from matplotlib.colors import LogNorm, Normalize

    finite = [v for v in values if v is not None and (v > 0 or not logarithmic)]
    if not finite:
        return (LogNorm if logarithmic else Normalize)(1.0, 10.0)
    low, high = min(finite), max(finite)
    if logarithmic:
        if high <= low * 1.01:
            low, high = low / 1.5, high * 1.5
        return LogNorm(low, high)
    if high - low < 1e-9:
        low, high = low - 0.5, high + 0.5
    return Normalize(low, high)


def _value_text(value: float, unit: str) -> str:
    return f"{value:.2f}" if unit == "s" else f"{value:.3g}"


def heat_map(robustness: RobustnessMap, metric: str):
    """The heat map of one metric: a row per loop, a column per design (side by side),
    each cell coloured by the metric and annotated with its value and mark.

    Returns
    -------
    matplotlib.figure.Figure
        Not attached to pyplot. Every cell's annotation is a text of its axes whose
        ``gid`` is ``cell:<payload index>:<E index>`` (what the tests read back).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    title, unit, scale, logarithmic = METRICS[metric]
    rows, cols = len(robustness.loops), len(robustness.designs)
    n_e, n_p = len(robustness.youngs_modulus), len(robustness.payload_mass)
    # A fixed layout [inches]: the constrained one took more than half the drawing time.
    ax_w, ax_h = 0.85 * n_e, 0.5 * n_p
    gap_w, gap_h = 0.75, 0.6  # tick labels and each panel's title
    left, right, top, bottom = 0.75, 1.25, 0.55, 0.55
    width = left + cols * ax_w + (cols - 1) * gap_w + right
    height = bottom + rows * ax_h + (rows - 1) * gap_h + top
    fig = Figure(figsize=(width, height))
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False, gridspec_kw={
        "left": left / width, "right": 1 - right / width, "bottom": bottom / height,
        "top": 1 - top / height, "wspace": gap_w / ax_w, "hspace": gap_h / ax_h}))
    everything = [c.shown(metric) for c in robustness.cells.values()]
    norm = _norm([v * scale for v in everything if v is not None], logarithmic)
    cmap = _colour_map()
    image = None
    for i, loop in enumerate(robustness.loops):
        for j, design in enumerate(robustness.designs):
            ax = axes[i, j]
            grid = robustness.loop_cells(design, loop)
            data = np.ma.masked_invalid(np.array(
                [[np.nan if c.shown(metric) is None else c.shown(metric) * scale for c in row]
                 for row in grid], dtype=float))
            image = ax.imshow(data, cmap=cmap, norm=norm, origin="lower", aspect="auto")
            for p, row in enumerate(grid):
                for e, cell in enumerate(row):
                    value = cell.shown(metric)
                    if value is None:
                        hatch = "xx" if cell.verdict == "failed" else ""
                        ax.add_patch(Rectangle((e - 0.5, p - 0.5), 1, 1, facecolor="0.85",
                                               hatch=hatch, edgecolor="0.6", linewidth=0))
                        text, colour = cell.mark, "black"
                    else:
                        text = _value_text(value * scale, unit)
                        if cell.mark:
                            text += f"\n{cell.mark}"
                        colour = _ink(cmap(norm(value * scale)))
                    if cell.verdict != "hold":
                        ax.add_patch(Rectangle((e - 0.47, p - 0.47), 0.94, 0.94, fill=False,
                                               edgecolor="crimson", linewidth=1.2))
                    ax.text(e, p, text, ha="center", va="center", fontsize=7, color=colour,
                            gid=f"cell:{p}:{e}")
            held = sum(c.verdict == "hold" for row in grid for c in row)
            ax.set_title(f"{design}: {loop_label(loop)} ({held}/{n_e * n_p} hold)",
                         fontsize=8)
            ax.set_xticks(range(n_e), [_factor(v, "youngs_modulus")
                                       for v in robustness.youngs_modulus], fontsize=7)
            ax.set_yticks(range(n_p), [_factor(v, "payload_mass")
                                       for v in robustness.payload_mass], fontsize=7)
            if i == rows - 1:
                ax.set_xlabel("Young's modulus (x 71.70 GPa)", fontsize=7)
            if j == 0:
                ax.set_ylabel("payload (x 3.405 kg)", fontsize=7)
    if image is not None:
        bar_axes = fig.add_axes((1 - (right - 0.2) / width, bottom / height, 0.15 / width,
                                 1 - (top + bottom) / height))
        bar = fig.colorbar(image, cax=bar_axes)
        bar.set_label(f"{title} [{unit}]")
    fig.suptitle(f"{title}; marks: V settles but vibrates at rest, - does not settle, "
                 "F failed (instance), n/r not run; outlined: does not hold", fontsize=8)
    return fig


def _colour_map():
    from matplotlib import colormaps

    return colormaps["viridis"]


def _ink(rgba) -> str:
    """Black on a light cell, white on a dark one."""
    r, g, b = rgba[:3]
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def map_files(metric: str) -> str:
    """The PNG of a metric's heat map (``map-settling_time.png``...)."""
    return f"map-{metric}.png"


def write_map(folder: Path, robustness: RobustnessMap,
              settings: Mapping[str, Any] | None = None) -> list[Path]:
    """Write ``map.md``, ``map.json`` and the heat maps (:func:`map_files`) into
    ``folder``.

    Parameters
    ----------
    folder : Path
    robustness : RobustnessMap
    settings : mapping, optional
        What ran (``master``, ``step``, ``stop``, ``plant_modes``, ``status``), for
        the header of ``map.md`` and ``map.json``.

    Returns
    -------
    list of Path
        The files written.
    """
    folder = Path(folder)
    settings = dict(settings or {})
    written = []
    for metric in METRICS:
        fig = heat_map(robustness, metric)
        path = folder / map_files(metric)
        fig.savefig(path, dpi=110, format="png", metadata={"Software": None})
        written.append(path)
    ran = ", ".join(f"{k} {v}" for k, v in settings.items() if v is not None)
    lines = [
        "# The robustness map", "",
        f"Written by `flexlink robustness` ({ran}). A point **holds** when its run "
        "completes, the hub angle settles in the 2 % band and the arm is quiet at rest "
        f"(rms tip deflection <= {TIP_RMS_LIMIT * 1e3:g} mm and rms torque <= "
        f"{TORQUE_RMS_LIMIT:g} N m at rest). Points that hold, per loop:", "",
        map_table(robustness), "",
        "Cells: 2 % settling time / peak |torque| [N m] / rms torque at rest [N m]; "
        "`V` settles but vibrates (its rms tip deflection at rest in brackets), `-` does "
        "not settle, `F instance` that FMU failed, `n/r` not run. Every point's metrics "
        "are in `sweep.csv`.", "",
        "## Heat maps", "",
    ]
    for metric, (title, unit, _, _) in METRICS.items():
        lines += [f"![{title} [{unit}]]({map_files(metric)})", ""]
    md = folder / "map.md"
    md.write_text("\n".join(lines))
    data = {
        "settings": settings,
        "limits": {"rms_tip_deflection_at_rest": TIP_RMS_LIMIT,
                   "rms_torque_at_rest": TORQUE_RMS_LIMIT},
        "grid": {"youngs_modulus": robustness.youngs_modulus,
                 "payload_mass": robustness.payload_mass},
        "loops": [loop_name(loop) for loop in robustness.loops],
        "designs": {d: robustness.counts(d) for d in robustness.designs},
        "figures": {metric: map_files(metric) for metric in METRICS},
    }
    js = folder / "map.json"
    js.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return [md, js, *written]
