"""Every relative link of the README and docs/ (every page, in every folder) points at a file of the checkout (the
README once linked ../shared, outside the repository), and docs/README.md, the index, links every page under docs/."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
PAGES = [REPO / "README.md", *sorted(DOCS.rglob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def _links(page: Path):
    for match in LINK.finditer(page.read_text()):
        target = match.group(1)
        if "://" in target or target.startswith("mailto:"):
            continue
        yield target, (page.parent / target).resolve()


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve_inside_the_repository(page):
    name = page.relative_to(REPO).as_posix()
    for target, resolved in _links(page):
        assert resolved.exists(), f"{name}: broken link {target}"
        assert REPO.resolve() in resolved.parents or resolved == REPO.resolve(), f"{name}: {target} leaves the repo"
    assert "shared/design/" not in page.read_text() or page != REPO / "README.md"


def test_the_index_links_every_page_under_docs():
    index = DOCS / "README.md"
    linked = {resolved for _, resolved in _links(index)}
    pages = {p.resolve() for p in DOCS.rglob("*.md") if p != index}
    assert pages, "no pages under docs/"
    missing = sorted(p.relative_to(DOCS.resolve()).as_posix() for p in pages - linked)
    assert not missing, f"docs/README.md does not link {missing}"
