"""JupyterLab as the README sets it up (``bash scripts/setup_lab.sh``, ``requirements-lab.txt``).

Skipped unless JupyterLab is installed beside the interpreter running the tests (the
project's requirements leave it out). Checks that

- ``jupyter labextension list`` reports jupyterlab-myst and jupytext's extension enabled
  and OK (JupyterLab 4.7.0 reports jupyterlab-myst 2.7.0 incompatible: the pins matter);
- the repository's settings make a Markdown file open with jupytext's notebook viewer,
  and the venv holds them where JupyterLab reads them;
- with Chromium on ``PATH``: a double-click on chapter 1 in JupyterLab's file browser
  opens it as a notebook whose equations render (an extension can be listed as OK and
  still fail to load in the page, as jupytext 1.19.8's does in JupyterLab 4.5.11).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OVERRIDES = ROOT / "jupyter" / "labconfig" / "default_setting_overrides.json"
DOCMANAGER = "@jupyterlab/docmanager-extension:plugin"

pytest.importorskip("jupyterlab", reason="JupyterLab is not installed (bash scripts/setup_lab.sh)")


def _jupyter() -> str:
    exe = BIN / "jupyter"
    return str(exe) if exe.exists() else "jupyter"


def _labextensions() -> str:
    proc = subprocess.run([_jupyter(), "labextension", "list"], capture_output=True, text=True, timeout=120)
    return re.sub(r"\x1b\[[0-9;]*m", "", proc.stdout + proc.stderr)  # no colour codes


@pytest.mark.parametrize("name", ["jupyterlab-myst", "jupyterlab-jupytext"])
def test_labextension_is_enabled_and_ok(name):
    listing = _labextensions()
    line = next((ln for ln in listing.splitlines() if ln.strip().startswith(name + " ")), None)
    assert line is not None, f"{name} is not installed:\n{listing}"
    assert re.search(r"\benabled\s+OK\b", line), f"{name} is not reported enabled and OK:\n{listing}"


def test_the_pins_are_installed():
    from importlib.metadata import version

    pins = dict(ln.split("==") for ln in (ROOT / "requirements-lab.txt").read_text().splitlines()
                if "==" in ln and not ln.startswith("#"))
    for name, pinned in pins.items():
        assert version(name) == pinned.strip(), f"{name} {version(name)} installed, requirements-lab.txt pins {pinned}"


def test_markdown_opens_as_a_jupytext_notebook():
    viewers = json.loads(OVERRIDES.read_text())[DOCMANAGER]["defaultViewers"]
    assert viewers["markdown"] == "Jupytext Notebook"
    from jupyterlab_server.settings_utils import _get_overrides

    # what JupyterLab started from this venv reads: the labconfig folders of jupyter's config path
    overrides, error = _get_overrides(str(Path(sys.prefix) / "share" / "jupyter" / "lab" / "settings"))
    assert not error
    assert overrides.get(DOCMANAGER, {}).get("defaultViewers", {}).get("markdown") == "Jupytext Notebook", (
        f"{sys.prefix}/etc/jupyter/labconfig/ lacks the settings: run bash scripts/setup_lab.sh")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(url: str, timeout: float = 60):
    end = time.time() + timeout
    while time.time() < end:
        try:
            return urllib.request.urlopen(url, timeout=2).read()
        except Exception:
            time.sleep(0.3)
    raise TimeoutError(url)


class _Page:
    """A tab of headless Chromium driven over the DevTools protocol."""

    def __init__(self, ws):
        self.ws, self.n = ws, 0

    def call(self, method, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.n:
                return msg.get("result", msg)

    def js(self, expr):
        return self.call("Runtime.evaluate", expression=expr, returnByValue=True)["result"].get("value")

    def wait(self, expr, timeout=60):
        end = time.time() + timeout
        while time.time() < end:
            if self.js(expr):
                return True
            time.sleep(0.5)
        return False


@pytest.mark.skipif(not (shutil.which("chromium") or shutil.which("chromium-browser")), reason="no Chromium")
def test_double_click_opens_a_chapter_as_a_notebook(tmp_path):
    websocket = pytest.importorskip("websocket")  # websocket-client, a dependency of jupyter-server
    home, token, port, cdp = tmp_path / "home", "t0ken", _free_port(), _free_port()
    env = dict(os.environ, HOME=str(home), JUPYTER_CONFIG_DIR=str(home / ".jupyter"))
    lab = subprocess.Popen([_jupyter(), "lab", "--no-browser", "--allow-root", f"--port={port}",
                            "--ServerApp.ip=127.0.0.1", f"--IdentityProvider.token={token}",
                            f"--ServerApp.root_dir={ROOT}"], env=env, cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    chrome = subprocess.Popen([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--remote-debugging-port={cdp}",
                               "--remote-allow-origins=*", "--window-size=1400,1000", "--no-first-run",
                               f"--user-data-dir={tmp_path / 'chrome'}", "--disable-background-networking",
                               "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(f"http://127.0.0.1:{port}/api/status?token={token}")
        tabs = json.loads(_wait_for(f"http://127.0.0.1:{cdp}/json"))
        page = _Page(websocket.create_connection(next(t for t in tabs if t["type"] == "page")["webSocketDebuggerUrl"]))
        page.call("Page.navigate", url=f"http://127.0.0.1:{port}/lab/tree/book/chapters?token={token}&reset")
        item = ".jp-DirListing-item[title*=\"01_task_and_world\"]"
        assert page.wait(f"!!document.querySelector('{item}')", 90), "the file browser never listed chapter 1"
        time.sleep(1)
        x, y = page.js(f"(() => {{ const r = document.querySelector('{item}').getBoundingClientRect(); "
                       "return [r.x + 30, r.y + r.height / 2]; })()")
        for count in (1, 2):
            for kind in ("mousePressed", "mouseReleased"):
                page.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=count)
        opened = page.wait("!!document.querySelector('.jp-Notebook .jp-Cell')", 60)
        editor = page.js("document.querySelectorAll('.jp-FileEditor').length")
        assert opened and not editor, "chapter 1 did not open as a notebook"
        # MyST markdown rendered: the equations are typeset, no raw {eq} role is left
        math = ".jp-Notebook mjx-container, .jp-Notebook .katex, .jp-Notebook .math"
        assert page.wait(f"document.querySelectorAll('{math}').length > 5", 60), \
            "the chapter's equations did not render"
        assert not page.js("document.querySelector('.jp-Notebook').innerText.includes('{eq}')")
    finally:
        chrome.kill()
        lab.terminate()
        try:
            lab.wait(10)
        except subprocess.TimeoutExpired:
            lab.kill()
