"""Every relative link of the README and docs/ points at a file of the checkout (the README once linked
../shared, outside the repository)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve_inside_the_repository(page):
    for match in re.finditer(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        target = match.group(1)
        if "://" in target or target.startswith("mailto:"):
            continue
        resolved = (page.parent / target).resolve()
        assert resolved.exists(), f"{page.name}: broken link {target}"
        assert REPO.resolve() in resolved.parents or resolved == REPO.resolve(), f"{page.name}: {target} leaves the repo"
    assert "shared/design/" not in page.read_text() or page.name != "README.md"
