"""The book builds at MGVN_BUDGET=smoke with warnings as errors, and chapter 1 shows its content.

Deselect with ``pytest -m "not book"`` (the build takes a few minutes).
"""

import re

import pytest

from book_build import build_book_once

pytestmark = pytest.mark.book


@pytest.fixture(scope="module")
def html():
    return build_book_once()


def _page(html, name):
    path = html / "chapters" / f"{name}.html"
    assert path.exists(), f"{path} was not built"
    return path.read_text(encoding="utf-8")


def test_every_page_of_the_toc_is_built(html):
    assert (html / "intro.html").exists()
    for name in ("01_task_and_world", "02_a3c", "03_multigoal_network_invdm", "04_multigoal_colearning",
                 "05_ablations_fig6", "06_multiple_scenes_fig7", "07_scene_generalisation_fig8",
                 "08_reproduction_summary", "appendix_performance", "appendix_scaling_out",
                 "appendix_reading_the_paper"):
        _page(html, name)


def test_preface_prints_the_budgets(html):
    page = (html / "intro.html").read_text(encoding="utf-8")
    for name in ("smoke", "book", "full"):
        assert f"MGVN_BUDGET={name}" in page


def test_chapter1_shows_the_gallery(html):
    page = _page(html, "01_task_and_world")
    m = re.search(r'<figure[^>]*id="fig-gallery".*?</figure>', page, re.S)
    assert m, "the gallery figure (fig-gallery) is missing"
    img = re.search(r'<img[^>]*src="([^"]+\.png)"', m.group(0))
    assert img, "the gallery figure holds no image"
    png = (html / "chapters" / img.group(1)).resolve()
    assert png.exists() and png.stat().st_size > 20_000, f"gallery image {png} missing or empty"


def test_chapter1_shows_the_random_vs_oracle_table(html):
    page = _page(html, "01_task_and_world")
    tables = re.findall(r"<table.*?</table>", page, re.S)
    table = next((t for t in tables if "episodes / 2000 frames" in t), None)
    assert table is not None, "the random vs oracle table is missing"
    for scene in ("Bathroom", "Bedroom", "LivingRoom", "Kitchen"):
        assert scene in table
    # each row holds "random / oracle" pairs of numbers
    assert len(re.findall(r"\d+(?:\.\d+)? / \d+", table)) >= 8
    assert "MGVN_BUDGET=smoke" in page


def test_chapter1_exercises_have_dropdown_solutions(html):
    page = _page(html, "01_task_and_world")
    assert page.count('class="admonition exercise') >= 3 or page.count("exercise") >= 3
    assert "dropdown" in page and "Solution to" in page
    assert "Traceback" not in page
