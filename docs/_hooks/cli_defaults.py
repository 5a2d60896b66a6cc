"""MkDocs hook: every command in the reference, with readable defaults.

The CLI imports most commands only when they run (``flexlink.cli.LazyGroup``);
mkdocs-click reads a group's ``commands``, so they are all imported first.

With click >= 8.2 a flag without a default reaches mkdocs-click as click's ``UNSET``
sentinel, which it prints as ``Sentinel.UNSET``; an option whose default is ``None`` (it
is taken from the preset or the FMU) is printed as ``None``. The page says "off" for the
first (a flag is off unless given) and "-" for the second (the option's help text names
the default that applies).
"""

from __future__ import annotations

_CELLS = {"<td><code>Sentinel.UNSET</code></td>": "<td>off</td>", "<td>None</td>": "<td>-</td>"}


def on_config(config, **_kwargs):
    from flexlink.cli import main

    main.resolve_all()
    return config


def on_page_content(html: str, page, **_kwargs) -> str:
    if page.file.src_uri != "reference/cli.md":
        return html
    for cell, shown in _CELLS.items():
        html = html.replace(cell, shown)
    return html
