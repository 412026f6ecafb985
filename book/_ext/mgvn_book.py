"""Sphinx glue for the mgvn book (loaded through ``local_extensions`` in ``_config.yml``).

``book/_vendor`` holds offline copies of JavaScript written by ``scripts/vendor_js.sh``:
the ipywidgets html-manager, require.js and MathJax 3. It is git-ignored and may be
absent (Sphinx warns about, and ``-W`` fails on, an ``html_static_path`` entry that
does not exist), so this extension wires it in only when it is there:

- ``_vendor`` joins ``html_static_path`` (its files land in ``_build/html/_static``;
  they are kept out of ``book/_static`` because jupyter-book adds every ``.js`` file
  found there to every page);
- ``nb_ipywidgets_js`` and ``mathjax_path`` point at the vendored files instead of
  a CDN, so widgets and equations render in a book opened offline.

Without ``_vendor`` the defaults (CDN) stay in force.

It also sets ``MGVN_PROGRESS=0`` (unless already set) in the build's environment,
which the kernels that execute the chapters inherit: training cells then draw no
progress bars into the build's log and pages, while the same cells in JupyterLab do.
"""

import os
from pathlib import Path

VENDOR = "_vendor"
REQUIREJS = "requirejs/require.min.js"
HTML_MANAGER = "html-manager/embed-amd.js"
MATHJAX = "mathjax/tex-mml-chtml.js"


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


def setup(app):
    os.environ.setdefault("MGVN_PROGRESS", "0")  # before any chapter's kernel starts
    app.connect("config-inited", _use_vendor)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
