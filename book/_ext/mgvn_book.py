"""Sphinx glue for the mgvn book (loaded through ``local_extensions`` in ``_config.yml``).

``book/_vendor`` holds offline copies of JavaScript (the ipywidgets html-manager,
require.js, MathJax) written by ``scripts/vendor_js.sh``. It is git-ignored and may be
absent; Sphinx warns about (and ``-W`` fails on) an ``html_static_path`` entry that
does not exist, so it is added here only when present.
"""

from pathlib import Path

VENDOR = "_vendor"


def _add_vendor(app, config):
    if (Path(app.srcdir) / VENDOR).is_dir() and VENDOR not in config.html_static_path:
        config.html_static_path.append(VENDOR)


def setup(app):
    app.connect("config-inited", _add_vendor)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
