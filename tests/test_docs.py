"""The README stays short and its links resolve; the documentation site's API reference covers every public
name; every code example of the README and the docs is one that a test runs.

The site itself (links and anchors between pages, docstrings) is checked by ``mkdocs build --strict`` in
``.ci/run``; these checks need no docs tools.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import particleviz
import particleviz.record

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
_DIRECTIVE = re.compile(r"^::: ([\w.]+)\s*$", re.M)


def _resolve(dotted: str) -> object:
    """The object at a mkdocstrings path: the longest importable module, then attributes."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise AssertionError(f"{dotted}: no module on that path")


def test_the_readme_fits_on_a_few_screens():
    assert len(README.read_text().splitlines()) <= 200


def test_every_relative_link_of_the_readme_resolves():
    links = _LINK.findall(README.read_text())
    local = [link for link in links if not re.match(r"[a-z]+:", link)]
    assert len(local) >= 10  # the picture and the docs pages
    for link in local:
        target = (ROOT / link.split("#")[0]).resolve()
        assert target.exists(), f"README.md links to {link}, which does not exist"
        assert ROOT in target.parents, link


def test_every_docs_page_is_in_the_site_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in DOCS.rglob("*.md"):
        assert re.search(rf":\s+{re.escape(page.relative_to(DOCS).as_posix())}\s*$", nav, re.M), page


def test_the_api_reference_documents_every_public_name():
    directives = [d for page in (DOCS / "api").glob("*.md") for d in _DIRECTIVE.findall(page.read_text())]
    documented = [_resolve(d) for d in directives]
    public = [(particleviz, name) for name in particleviz.__all__ if name != "record"]
    public += [(particleviz.record, name) for name in particleviz.record.__all__]
    for module, name in public:
        obj = getattr(module, name)
        assert any(o is obj for o in documented), f"{module.__name__}.{name} is not in docs/api/"
    assert "particleviz.record" in directives  # the subpackage's own page


def test_every_code_example_is_one_a_test_runs():
    """The README's tour (tests/test_readme.py), the extending page's six blocks (tests/test_extending.py)
    and the constraints page's example (tests/test_constraints.py): a new example needs a test too."""
    blocks = {str(p.relative_to(ROOT)): len(re.findall(r"```python\n", p.read_text()))
              for p in [README, *DOCS.rglob("*.md")]}
    assert {k: v for k, v in blocks.items() if v} == {
        "README.md": 1, "docs/extending.md": 6, "docs/constraints.md": 1}
