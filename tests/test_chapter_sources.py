"""The book's sources, read as text: endings, citations of the paper, and the links from the code's
``DEVIATION`` comments to the appendix *How we read the paper* (no build needed)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BOOK = ROOT / "book"
APPENDIX = BOOK / "chapters" / "appendix_reading_the_paper.md"
POINTER = re.compile(r"How we read the paper,\s*(?:#\s*)?([a-z0-9-]+)")


def _toc_pages() -> list[Path]:
    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    files = [c["file"] for part in toc["parts"] for c in part["chapters"]]
    return [BOOK / f"{f}.md" for f in files]


def _anchors() -> set[str]:
    return set(re.findall(r"^\(([a-z0-9-]+)\)=$", APPENDIX.read_text(), flags=re.M))


def _deviations() -> list[tuple[Path, int, str]]:
    """``(file, line, comment text)`` of every DEVIATION note in the library, continuation lines joined."""
    out = []
    for path in sorted((ROOT / "mgvn").rglob("*.py")):
        lines = path.read_text().splitlines()
        for i, line in enumerate(lines):
            if "DEVIATION:" not in line:
                continue
            text = [line]
            for nxt in lines[i + 1:]:
                stripped = nxt.strip()
                if not stripped or "DEVIATION:" in nxt:
                    break
                if not (stripped.startswith("#") or line.lstrip().startswith("DEVIATION")):
                    break
                text.append(stripped)
            out.append((path, i + 1, " ".join(text)))
    return out


def test_the_reading_appendix_is_in_the_book():
    assert APPENDIX in _toc_pages()


@pytest.mark.parametrize("page", _toc_pages(), ids=lambda p: p.stem)
def test_every_page_ends_with_a_summary_and_a_try_next_list(page):
    headings = re.findall(r"^## (.+)$", page.read_text(), flags=re.M)
    assert headings[-2:] == ["Summary", "Try next"], f"{page.name} ends with {headings[-2:]}"
    try_next = page.read_text().split("\n## Try next\n", 1)[1]
    assert re.search(r"^- ", try_next, flags=re.M), f"{page.name}: Try next has no list"


@pytest.mark.parametrize("page", _toc_pages(), ids=lambda p: p.stem)
def test_pages_cite_the_paper_not_a_private_specification(page):
    assert "SPEC" not in page.read_text(), f"{page.name} cites SPEC"


def test_every_deviation_in_the_library_points_to_an_entry_of_the_appendix():
    anchors = _anchors()
    assert len(anchors) >= 20
    missing, unknown = [], []
    for path, line, text in _deviations():
        where = f"{path.relative_to(ROOT)}:{line}"
        m = POINTER.search(text)
        if m is None:
            missing.append(where)
        elif m.group(1) not in anchors:
            unknown.append(f"{where} -> {m.group(1)}")
    assert not unknown, f"pointers to no entry: {unknown}"
    assert not missing, f"DEVIATION notes that do not point to the appendix: {missing}"


def test_the_appendix_lists_each_entry_in_its_table():
    text = APPENDIX.read_text()
    table = set(re.findall(r"^\| \{ref\}`([a-z0-9-]+)` \|", text, flags=re.M))
    assert table == _anchors() - {"app-reading-paper"}
