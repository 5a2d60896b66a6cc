"""MkDocs hook: the FMU variable tables and the study figure, from the sources.

A page line ``<!-- fmu-variables: KEY -->`` (KEY one of ``flexlink fmus build``'s
names: plant, csmc, fsmc, observer, encoder) becomes the table of that FMU's
variables, written from the slave class's ``VARIABLES``: the one table the model
description is built from, so the page cannot drift from the FMU.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from mkdocs.structure.files import File

_MARKER = re.compile(r"^<!-- fmu-variables: (\w+) -->$", re.MULTILINE)
_ROOT = Path(__file__).resolve().parents[2]
# Figures written by scripts outside docs/ (kept where their script writes them).
_EXTERNAL_FIGURES = {"img/encoder_noise.png": _ROOT / "studies" / "encoder_noise.png"}


def _number(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value == math.pi:
            return "pi"
        if value == math.pi / 2:
            return "pi/2"
        if value == -math.pi:
            return "-pi"
        return f"{value:.6g}"
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def variable_table(key: str) -> str:
    """The Markdown table of one FMU's variables (inputs, outputs, parameters)."""
    from flexlink.fmus.build import FMU_SPECS

    if key not in FMU_SPECS:
        raise ValueError(f"fmu-variables: unknown FMU {key!r}; known: {', '.join(FMU_SPECS)}")
    spec = FMU_SPECS[key]
    rows = [f"Model identifier `{spec.model_identifier}` (`{spec.model_identifier}.fmu`).", "",
            "| variable | causality | type | unit | start | range | description |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    order = {"input": 0, "output": 1, "parameter": 2, "local": 3}
    for var in sorted(spec.slave_class().VARIABLES, key=lambda v: order[v.causality]):
        if var.min is None and var.max is None:
            bounds = ""
        else:
            low = "" if var.min is None else _number(var.min)
            high = "" if var.max is None else _number(var.max)
            bounds = f"[{low}, {high}]" if low and high else (f">= {low}" if low else f"<= {high}")
        description = var.description
        if var.causality == "output" and var.depends_on:
            description += "; direct feedthrough from " + ", ".join(
                f"`{d}`" for d in var.depends_on)
        rows.append("| " + " | ".join([
            f"`{var.name}`", var.causality, var.type, var.unit or "",
            f"`{_number(var.start)}`", bounds, _cell(description)]) + " |")
    return "\n".join(rows)


def on_page_markdown(markdown: str, **_kwargs) -> str:
    return _MARKER.sub(lambda m: variable_table(m.group(1)), markdown)


def on_files(files, config, **_kwargs):
    for dest, source in _EXTERNAL_FIGURES.items():
        files.append(File.generated(config, dest, abs_src_path=str(source)))
    return files
