"""Sphinx glue for the mgvn book (loaded through ``local_extensions`` in ``_config.yml``).

**Offline JavaScript.** ``book/_vendor`` holds offline copies of JavaScript written by
``scripts/vendor_js.sh``: the ipywidgets html-manager, require.js and MathJax 3. It is
git-ignored and may be absent (Sphinx warns about, and ``-W`` fails on, an
``html_static_path`` entry that does not exist), so this extension wires it in only
when it is there:

- ``_vendor`` joins ``html_static_path`` (its files land in ``_build/html/_static``;
  they are kept out of ``book/_static`` because jupyter-book adds every ``.js`` file
  found there to every page);
- ``nb_ipywidgets_js`` and ``mathjax_path`` point at the vendored files instead of
  a CDN, so widgets and equations render in a book opened offline.

Without ``_vendor`` the defaults (CDN) stay in force.

**Progress bars.** It sets ``MGVN_PROGRESS=0`` (unless already set) in the build's
environment, which the kernels that execute the chapters inherit: training cells then
draw no progress bars into the build's log and pages, while the same cells in
JupyterLab do.

**The execution cache, keyed by budget and library.** With ``execute_notebooks: cache``
myst-nb keeps executed notebooks in a jupyter-cache folder, matched by their code cells
and kernel only. A chapter's outputs also depend on ``MGVN_BUDGET`` and on the library
it imports, so the folder is chosen per *key*: the budget in force (resolved as
``mgvn.budget.current()`` resolves it) and a digest of ``mgvn/``, ``results/`` (the
stored runs the chapters read), ``requirements.txt`` and ``pyproject.toml``.
``nb_execution_cache_path`` becomes ``<output>/_build/.jupyter_cache/<budget>-<digest>``
(:func:`cache_key`). A new key is a new, empty folder, so every chapter executes again;
and because ``nb_execution_cache_path`` is a Sphinx configuration value that rebuilds
the environment, Sphinx re-reads every page when the key changes, also in a build
without ``--all``. Folders of other keys of the same budget are deleted.

**Two chapters at a time.** myst-nb executes a notebook when Sphinx reads it, one after
another. Before Sphinx reads, this extension finds the pages to be read whose notebook
is not in the cache and executes them side by side (``MGVN_BOOK_JOBS`` processes,
default 2), the longest first by their last run time, storing each into the cache as
myst-nb would (same reader, so the same hash). Their kernels run with
``OMP_WAIT_POLICY=PASSIVE`` (unless set): side by side, spinning OpenMP threads would slow
both kernels many times over; and with ``MGVN_THREADS`` (unless set) at the cores per kernel,
which caps every learner's torch threads (:func:`mgvn.runs.threads_for`). Sphinx's read then finds them there.
A notebook that fails stops the build with its traceback when
``nb_execution_raise_on_error`` is set.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import multiprocessing
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sphinx.errors import ExtensionError
from sphinx.util import logging

logger = logging.getLogger(__name__)

VENDOR = "_vendor"
REQUIREJS = "requirejs/require.min.js"
HTML_MANAGER = "html-manager/embed-amd.js"
MATHJAX = "mathjax/tex-mml-chtml.js"

ROOT = Path(__file__).resolve().parents[2]
# what a chapter's outputs depend on besides its own code cells and the budget
KEYED_PATHS = ("mgvn", "results", "requirements.txt", "pyproject.toml")
RUNTIMES = "runtimes.json"  # last execution seconds per page, beside the key folders


def _use_vendor(app, config):
    vendor = Path(app.srcdir) / VENDOR
    if not vendor.is_dir():
        return
    if VENDOR not in config.html_static_path:
        config.html_static_path.append(VENDOR)
    if (vendor / REQUIREJS).is_file() and (vendor / HTML_MANAGER).is_file():
        config.nb_ipywidgets_js = {REQUIREJS: {}, HTML_MANAGER: {}}
    if (vendor / MATHJAX).is_file():
        config.mathjax_path = MATHJAX


# --- the cache key ---------------------------------------------------------------------

def budget_name() -> str:
    """The budget the chapters' kernels will use (``mgvn/budget.py``, loaded without ``mgvn``)."""
    spec = importlib.util.spec_from_file_location("_mgvn_budget", ROOT / "mgvn" / "budget.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    try:
        spec.loader.exec_module(module)
        return module.current().name
    finally:
        del sys.modules[spec.name]


def _keyed_files(root: Path = ROOT) -> list[str]:
    """Files under :data:`KEYED_PATHS`: tracked or untracked but not git-ignored."""
    try:
        out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z", "--", *KEYED_PATHS],
                             cwd=root, capture_output=True, check=True).stdout
        return sorted({p for p in out.decode().split("\0") if p})
    except (OSError, subprocess.CalledProcessError):  # no git: every file but caches
        files = []
        for name in KEYED_PATHS:
            path = root / name
            found = [path] if path.is_file() else path.rglob("*")
            files += [str(p.relative_to(root)) for p in found if p.is_file()
                      and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".tmp")]
        return sorted(files)


def library_digest(root: Path = ROOT) -> str:
    """A digest of the files of :data:`KEYED_PATHS` (names and contents), 12 hex digits."""
    h = hashlib.sha256()
    for rel in _keyed_files(root):
        path = root / rel
        if not path.is_file():  # deleted in the work tree but still in git's index
            continue
        h.update(rel.encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()[:12]


def cache_key() -> str:
    """``<budget>-<library digest>``: the name of this build's execution-cache folder."""
    return f"{budget_name()}-{library_digest()}"


def _use_keyed_cache(app, config):
    if config.nb_execution_mode != "cache":
        return
    key = cache_key()
    base = Path(app.outdir).parent / ".jupyter_cache"
    config.nb_execution_cache_path = str(base / key)
    budget = key.split("-")[0]
    for old in base.glob(f"{budget}-*"):  # other libraries at this budget: stale
        if old.is_dir() and old.name != key:
            shutil.rmtree(old, ignore_errors=True)
    logger.info(f"mgvn_book: execution cache {base / key}")


# --- executing the stale notebooks side by side --------------------------------------

def _execute(task):
    """In a worker process: execute one notebook as myst-nb's cache client does."""
    from jupyter_cache.executors.utils import single_nb_execution

    docname, nb, cwd, timeout, allow_errors = task
    # kernels side by side: OpenMP threads that spin while they wait (libgomp's default) would
    # take the cores from the other kernel; measured here, two kernels of 2 torch threads each ran
    # a small network at 8-13 steps/s with the default and about 200 with PASSIVE
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # and each kernel takes its share of the cores (mgvn.runs.threads_for reads MGVN_THREADS): two
    # kernels of 2 torch threads each on 2 cores ran chapters 5 and 6 two to four times slower than alone
    jobs = max(1, int(os.environ.get("MGVN_BOOK_JOBS", "2")))
    os.environ.setdefault("MGVN_THREADS", str(max(1, (os.cpu_count() or 1) // jobs)))
    with (tempfile.TemporaryDirectory() if cwd is None else contextlib.nullcontext(cwd)) as where:
        result = single_nb_execution(nb, cwd=where, allow_errors=allow_errors, timeout=timeout,
                                     meta_override=True)
    return docname, nb, result.time, result.exc_string if result.err is not None else None


def _stale_notebooks(env, docnames):
    """``(docname, path, notebook, read_fmt, nb_config)`` of the pages whose notebook the cache lacks."""
    from jupyter_cache import get_cache
    from myst_nb.core.read import create_nb_reader

    nb_config = env.mystnb_config
    cache = get_cache(nb_config.execution_cache_path)
    stale = []
    for docname in docnames:
        path = Path(env.doc2path(docname))
        if path.suffix not in (".md", ".ipynb"):
            continue
        text = path.read_text(encoding="utf-8")
        reader = create_nb_reader(str(path), env.myst_config, nb_config, text)
        if reader is None:
            continue
        nb = reader.read(text)
        config = nb_config
        if nb_config.metadata_key in nb.metadata:
            try:
                config = nb_config.copy(**dict(nb.metadata[nb_config.metadata_key]))
            except Exception:  # myst-nb warns about it when it reads the page
                pass
        if config.execution_mode != "cache" or any(
                path.match(p) for p in config.execution_excludepatterns):
            continue
        try:
            cache.match_cache_notebook(nb)
        except KeyError:
            stale.append((docname, path, nb, reader.read_fmt, config))
    return cache, stale


def _pre_execute(app, env, docnames):
    if env.mystnb_config.execution_mode != "cache" or not docnames:
        return
    from jupyter_cache.base import CacheBundleIn

    cache, stale = _stale_notebooks(env, docnames)
    if not stale:
        return
    jobs = max(1, int(os.environ.get("MGVN_BOOK_JOBS", "2")))
    runtimes_file = Path(env.mystnb_config.execution_cache_path).parent / RUNTIMES
    try:
        runtimes = json.loads(runtimes_file.read_text())
    except (OSError, ValueError):
        runtimes = {}
    stale.sort(key=lambda s: -runtimes.get(s[0], 0.0))  # the longest first
    paths = {docname: path for docname, path, *_ in stale}
    tasks = [(docname, nb, None if config.execution_in_temp else str(path.parent), config.execution_timeout,
              config.execution_allow_errors) for docname, path, nb, _, config in stale]
    read_fmt = {docname: fmt for docname, _, _, fmt, _ in stale}
    logger.info(f"mgvn_book: executing {len(tasks)} notebook(s), {min(jobs, len(tasks))} at a time")
    start, failed = time.time(), []
    with multiprocessing.get_context("fork").Pool(min(jobs, len(tasks)), maxtasksperchild=1) as pool:
        for docname, nb, seconds, error in pool.imap_unordered(_execute, tasks, chunksize=1):
            runtimes[docname] = round(seconds, 1)
            if error is not None:
                failed.append((docname, error))
                logger.warning(f"mgvn_book: {docname} failed after {seconds:.0f} s:\n{error}")
                continue
            if read_fmt[docname] is not None:
                record = cache.add_nb_to_project(str(paths[docname]), read_data=read_fmt[docname])
            else:
                record = cache.add_nb_to_project(str(paths[docname]))
            cache.cache_notebook_bundle(CacheBundleIn(nb, record.uri, data={"execution_seconds": seconds}),
                                        check_validity=False, overwrite=True)
            logger.info(f"mgvn_book: executed {docname} in {seconds:.0f} s")
    runtimes_file.parent.mkdir(parents=True, exist_ok=True)
    runtimes_file.write_text(json.dumps(runtimes, indent=1, sort_keys=True))
    logger.info(f"mgvn_book: {len(tasks)} notebook(s) executed in {time.time() - start:.0f} s")
    if failed and env.mystnb_config.execution_raise_on_error:
        raise ExtensionError("executing notebook(s) failed: " + ", ".join(d for d, _ in failed))


def setup(app):
    os.environ.setdefault("MGVN_PROGRESS", "0")  # before any chapter's kernel starts
    app.connect("config-inited", _use_vendor)
    app.connect("config-inited", _use_keyed_cache)
    app.connect("env-before-read-docs", _pre_execute)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
