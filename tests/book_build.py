"""Build the book once per test session at ``MGVN_BUDGET=smoke`` and share the HTML.

``build_book_once()`` returns the folder holding the built HTML
(``.../_build/html``). The first caller in a test session builds, later callers
(any test module, any pytest-xdist worker of the same run) get the same folder:

- within a process the result is memoised;
- across processes a file lock serialises the build and a marker file records
  which test run built it, so a second process of the same run reuses it, and a
  later run builds afresh (chapters and library may have changed).

Every page is re-read (``--all``), but executed chapters come from the build's
jupyter-cache folder, ``<output>/_build/.jupyter_cache/smoke-<digest>``, keyed by the
budget and a digest of the library (``book/_ext/mgvn_book.py``): a run after a change of
the library, the stored results or a chapter's code executes what changed, and a run
with nothing changed executes nothing. Outputs of another budget are never reused.

The build goes to ``build/book-smoke/`` at the repository root (git-ignored), not to
``book/_build``, so a user's ``book`` budget build is left alone. Set
``MGVN_BOOK_TEST_DIR`` to build elsewhere. The vendored JavaScript
(``scripts/vendor_js.sh``) is fetched first when that script exists, so that
browser tests see widgets and equations as a reader does.
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BOOK = ROOT / "book"
BUILD_TIMEOUT_S = 1800

_built: Path | None = None
_log: str = ""


class BookBuildError(RuntimeError):
    """The book build failed; the message holds the tail of its log."""


def output_dir() -> Path:
    return Path(os.environ.get("MGVN_BOOK_TEST_DIR", ROOT / "build" / "book-smoke"))


def _run_token() -> str:
    # the same for every xdist worker of one run; else this process
    return os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid-{os.getpid()}"


def _jupyter_book() -> list[str]:
    exe = Path(sys.executable).with_name("jupyter-book")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "jupyter_book"]


def build_log() -> str:
    """The log of the build this process ran (empty if it reused one)."""
    return _log


def build_book_once() -> Path:
    """Build the book at ``MGVN_BUDGET=smoke`` (once per test run); return its HTML folder."""
    global _built, _log
    if _built is not None:
        return _built
    out = output_dir()
    out.mkdir(parents=True, exist_ok=True)
    html = out / "_build" / "html"
    marker = out / "built-by"
    token = _run_token()
    with open(out / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second process waits here for the first one's build
        try:
            if (marker.exists() and marker.read_text().strip() == token
                    and (html / "index.html").exists()):
                _built = html
                return html
            marker.unlink(missing_ok=True)
            env = dict(os.environ, MGVN_BUDGET="smoke")
            vendor = ROOT / "scripts" / "vendor_js.sh"
            if vendor.exists():
                v = subprocess.run(["bash", str(vendor)], cwd=ROOT, env=env, capture_output=True, text=True)
                if v.returncode != 0:  # offline: the book still builds, from CDN links
                    print(f"book_build: vendor_js.sh failed ({v.returncode}): {v.stderr[-500:]}",
                          file=sys.stderr)
            start = time.time()
            proc = subprocess.run([*_jupyter_book(), "build", str(BOOK), "--path-output", str(out), "--all",
                                   "-W", "--keep-going"], cwd=ROOT, env=env, capture_output=True, text=True,
                                  timeout=BUILD_TIMEOUT_S)
            _log = proc.stdout + proc.stderr
            if proc.returncode != 0:
                raise BookBuildError(f"jupyter-book build failed (exit {proc.returncode}) after "
                                     f"{time.time() - start:.0f} s:\n{_log[-6000:]}")
            if not (html / "index.html").exists():
                raise BookBuildError(f"the build succeeded but wrote no {html / 'index.html'}:\n{_log[-3000:]}")
            marker.write_text(token)
            _built = html
            return html
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
