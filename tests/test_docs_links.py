"""Every link between the README and the pages of docs/ names a page and a heading that exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def anchors(path: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings (lower case, punctuation dropped, spaces to dashes)."""
    text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.DOTALL)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"^#{1,6} (.+)$", text, flags=re.MULTILINE)}


def links(path: Path) -> list[tuple[str, str]]:
    return re.findall(r"\]\(((?!https?:)[^)#\s]*\.md)?(?:#([^)\s]+))?\)", path.read_text(encoding="utf-8"))


@pytest.mark.parametrize("path", DOCUMENTS, ids=[p.name for p in DOCUMENTS])
def test_every_link_names_an_existing_page_and_heading(path):
    assert links(path) or path.name != "README.md"
    for target, anchor in links(path):
        page = (path.parent / target).resolve() if target else path
        assert page.is_file(), f"{path.name} links to {target}, which does not exist"
        if anchor:
            assert anchor in anchors(page), f"{path.name} links to {target}#{anchor}: no such heading"


def test_every_page_of_docs_is_linked_from_the_readme():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f"docs/{page.name}" in readme, f"docs/{page.name} is not linked from the README"
