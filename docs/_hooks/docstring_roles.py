"""MkDocs hook: the Sphinx roles of the numpydoc docstrings on the Python API page.

The docstrings cross-reference with Sphinx roles (``:func:`simulate```,
``:class:`~flexlink.export.UnvalidatedExportWarning```), which mkdocstrings leaves as
text (``:func:`` before the code). This hook drops the role, shortens a ``~`` target
to its last name, as Sphinx shows it, and links a target the page documents to its
entry.
"""

from __future__ import annotations

import html as html_lib
import re

#: A role as mkdocstrings renders it: ``:func:<code>target</code>``.
_ROLE = re.compile(r":(?:func|class|meth|attr|mod|data|exc|obj):<code>(~?)([\w.]+)</code>")
#: The module whose objects the page documents (``::: flexlink.api.NAME``).
_MODULE = "flexlink.api"


def on_page_content(html: str, page, **_kwargs) -> str:
    if page.file.src_uri != "reference/python-api.md":
        return html
    documented = set(re.findall(r'id="' + re.escape(_MODULE) + r'\.([\w.]+)"', html))

    def replace(match: re.Match) -> str:
        short, target = match.groups()
        name = target.rsplit(".", 1)[-1] if short else target
        local = target.removeprefix(_MODULE + ".")
        code = f"<code>{html_lib.escape(name)}</code>"
        if local in documented:
            return f'<a href="#{_MODULE}.{local}">{code}</a>'
        return code

    return _ROLE.sub(replace, html)
