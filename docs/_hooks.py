"""mkdocs hook (mkdocs.yml ``hooks:``): the docstrings are written for Sphinx-style roles
(``:class:`Simulation```, ``:func:`~particleviz.record.readers.load_recording```), which markdown renders
as the role's text before the code. Drop the role, and with ``~`` the path before the last name, as Sphinx
shows them."""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:class|meth|func|mod|data|attr|exc|obj):<code>(~)?([^<]*)</code>")


def _shown(match: re.Match[str]) -> str:
    tilde, target = match.groups()
    return f"<code>{target.rsplit('.', 1)[-1] if tilde else target}</code>"


def on_page_content(html: str, **kwargs: object) -> str:
    return _ROLE.sub(_shown, html)
