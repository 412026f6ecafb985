"""Built chapter pages in a real browser: the meshcat scene and the widgets render offline.

Headless Debian ``chromium`` opens chapter 1 of the book built at
``MGVN_BUDGET=smoke`` (``tests/book_build.py``) with every host name unresolvable,
so anything fetched from the network would be missing. A copy of the page with a
small script added reports where the 3D scene and the explorer are; a screenshot
of a window tall enough to hold both (headless Chromium paints nothing after a
scroll) is then checked for non-blank pixels in those two rectangles.
"""

from __future__ import annotations

import html as html_lib
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                             shutil.which("google-chrome")) if p), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (scripts/test.sh installs Debian's)")

PAGE = "chapters/01_task_and_world.html"
WIDTH = 1280
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
         "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=30000"]

# writes the targets' page rectangles and some widget facts into the DOM, once the widgets had time to render
_PROBE = """<script>
(function () {
  // polls (no reliance on the load event's timing under virtual time): once the explorer's
  // images have loaded, record where things are, press play, and record again a little later
  var pre = document.createElement("pre");
  pre.id = "mgvn-probe";
  var out = {phase: "waiting"};
  function write() { pre.textContent = JSON.stringify(out); }
  function targets() {
    return {meshcat: document.querySelector(".mgvn-meshcat"),
            widgets: document.querySelector(".widget-vbox")};
  }
  var ticks = 0, pressedAt = -1;
  var timer = setInterval(function () {
    ticks += 1;
    if (!pre.parentNode && document.body) document.body.appendChild(pre);
    var t = targets();
    var imgs = Array.from(document.querySelectorAll(".widget-image"));
    var loaded = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
    if (pressedAt < 0) {
      if (!(t.widgets && loaded > 0) && ticks < 150) { out.ticks = ticks; write(); return; }
      for (var k in t) {
        if (t[k]) { var r = t[k].getBoundingClientRect(); out[k] = [r.left, r.top + window.scrollY, r.width, r.height]; }
      }
      out.images = imgs.length;
      out.images_loaded = loaded;
      out.sliders = document.querySelectorAll(".widget-slider").length;
      out.text_before = t.widgets ? t.widgets.innerText : "";
      // the explorer's play button: jslink in the page must step the slider and the panels
      var play = t.widgets ? t.widgets.querySelector(".widget-play button") : null;
      out.play_button = !!play;
      try { if (play) play.click(); } catch (e) { out.play_error = String(e); }
      out.phase = "pressed";
      pressedAt = ticks;
      write();
    } else if (ticks - pressedAt === 12) {
      out.text_after = t.widgets ? t.widgets.innerText : "";
      // then pick the second policy: the policy buttons select a child of a Stack
      var buttons = t.widgets ? t.widgets.querySelectorAll(".widget-toggle-buttons button") : [];
      out.policy_buttons = buttons.length;
      if (buttons.length > 1) buttons[1].click();
      write();
    } else if (ticks - pressedAt >= 16) {
      out.text_second_policy = t.widgets ? t.widgets.innerText : "";
      out.phase = "done";
      write();
      clearInterval(timer);
    }
  }, 200);
})();
</script>"""


@pytest.fixture(scope="module")
def built_page():
    from book_build import build_book_once

    html = build_book_once()
    page = html / PAGE
    assert page.exists(), f"the book build wrote no {page}"
    return page


def _chromium(args: list[str], height: int = 1000, timeout: float = 180) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run([CHROMIUM, *FLAGS, f"--window-size={WIDTH},{height}", f"--user-data-dir={profile}",
                               *args], capture_output=True, text=True, timeout=timeout)


def _probe_copy(page: Path) -> Path:
    """A copy of ``page`` beside it (so relative links resolve) with the probe script."""
    text = page.read_text(encoding="utf-8")
    copy = page.with_name(f"_browser_test_{page.name}")
    copy.write_text(text.replace("</body>", _PROBE + "</body>", 1), encoding="utf-8")
    return copy


@pytest.fixture(scope="module")
def layout(built_page):
    copy = _probe_copy(built_page)
    try:
        r = _chromium(["--dump-dom", copy.as_uri()])
    finally:
        copy.unlink(missing_ok=True)
    m = re.search(r'<pre id="mgvn-probe"[^>]*>(.*?)</pre>', r.stdout, re.S)
    assert m, f"the probe did not run; chromium said: {r.stderr[-2000:]}"
    found = json.loads(html_lib.unescape(m.group(1)))
    assert found.get("phase") == "done", f"the page did not finish rendering in virtual time: {found}"
    return found


def _screenshot(page: Path, height: int, out: Path):
    from PIL import Image

    r = _chromium([f"--screenshot={out}", page.as_uri()], height=height)
    assert out.exists(), f"no screenshot; chromium said: {r.stderr[-2000:]}"
    return np.asarray(Image.open(out).convert("RGB"))


def _region(img: np.ndarray, rect) -> np.ndarray:
    left, top, width, height = rect
    x0, x1 = int(left) + 2, int(left + width) - 2
    y0, y1 = int(top) + 2, min(int(top + height), img.shape[0]) - 2
    assert x1 - x0 > 100 and y1 - y0 > 100, f"region too small: {rect}"
    return img[y0:y1, x0:x1]


def _colours(region: np.ndarray) -> int:
    q = (region // 16).reshape(-1, 3).astype(np.int64)
    return len(np.unique(q[:, 0] * 256 + q[:, 1] * 16 + q[:, 2]))


def test_page_loads_nothing_from_the_network(built_page):
    text = built_page.read_text(encoding="utf-8")
    remote = re.findall(r'<script[^>]+src="(https?://[^"]+)"', text)
    assert not remote, f"scripts from the network: {remote}"
    assert "html-manager/embed-amd.js" in text and "require.min.js" in text  # the vendored copies


def test_widgets_render_offline(layout):
    assert "widgets" in layout, f"no widget rendered in the page: {layout}"
    assert layout["images"] > 0 and layout["images_loaded"] > 0, layout
    assert layout["sliders"] >= 1, layout


def test_explorer_steps_in_the_static_page(layout):
    # no kernel: the play button, slider and panels are linked in the browser (jslink)
    before = re.search(r"step (\d+) of (\d+)", layout.get("text_before", ""))
    after = re.search(r"step (\d+) of (\d+)", layout.get("text_after", ""))
    assert layout.get("play_button") and before and after, layout
    assert int(before.group(1)) == 0 and int(after.group(1)) > 0, (before.group(0), after.group(0))
    assert layout.get("policy_buttons", 0) >= 2, layout
    first = layout["text_before"].split(" on ")[0].split()[-1]
    second = layout["text_second_policy"].split(" on ")[0].split()[-1]
    assert first != second, f"picking the second policy did not change the episode shown ({first!r})"


def test_meshcat_canvas_and_explorer_are_not_blank(built_page, layout, tmp_path):
    assert "meshcat" in layout and "widgets" in layout, f"a target is missing from the page: {layout}"
    bottom = max(layout[k][1] + layout[k][3] for k in ("meshcat", "widgets"))
    shot = _screenshot(built_page, int(bottom) + 100, tmp_path / "chapter.png")
    region = _region(shot, layout["meshcat"])
    not_white = (region.min(axis=2) < 235).mean()
    assert not_white > 0.5 and _colours(region) > 40, \
        f"the 3D scene looks blank: {not_white:.0%} non-white, {_colours(region)} colours (see {tmp_path})"
    region = _region(shot, layout["widgets"])
    not_white = (region.min(axis=2) < 235).mean()
    assert not_white > 0.1 and _colours(region) > 40, \
        f"the explorer looks blank: {not_white:.0%} non-white, {_colours(region)} colours (see {tmp_path})"
