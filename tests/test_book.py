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


def _book_extension():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "book" / "_ext" / "mgvn_book.py"
    spec = importlib.util.spec_from_file_location("mgvn_book_ext", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_execution_cache_is_keyed_by_budget(monkeypatch):
    ext = _book_extension()
    monkeypatch.setenv("MGVN_BUDGET", "smoke")
    smoke = ext.cache_key()
    monkeypatch.setenv("MGVN_BUDGET", "book")
    book = ext.cache_key()
    assert smoke.startswith("smoke-") and book.startswith("book-")
    assert smoke.split("-", 1)[1] == book.split("-", 1)[1]  # the same library


def test_the_execution_cache_is_keyed_by_the_library(tmp_path):
    ext = _book_extension()
    (tmp_path / "mgvn").mkdir()
    source = tmp_path / "mgvn" / "a3c.py"
    source.write_text("GAMMA = 0.99\n")
    before = ext.library_digest(tmp_path)
    (tmp_path / "mgvn" / "__pycache__").mkdir()
    (tmp_path / "mgvn" / "__pycache__" / "a3c.cpython-311.pyc").write_bytes(b"\0")
    assert ext.library_digest(tmp_path) == before  # byte code is not the library
    source.write_text("GAMMA = 0.9\n")
    assert ext.library_digest(tmp_path) != before
    source.write_text("GAMMA = 0.99\n")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "run.json").write_text("{}")
    assert ext.library_digest(tmp_path) != before  # stored results count too


def test_the_build_used_the_keyed_cache(html):
    cache = html.parent / ".jupyter_cache"
    folders = [p.name for p in cache.iterdir() if p.is_dir()]
    assert any(name.startswith("smoke-") for name in folders), folders
    assert not any(name.startswith(("book-", "full-")) for name in folders), folders
