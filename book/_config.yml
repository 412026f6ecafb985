# jupyter-book 1.x (2.x cannot build offline). Built by scripts/build_book.sh.
title: "Visual navigation with multiple goals"
author: "the mgvn contributors"
copyright: "2026"
logo: ""
only_build_toc_files: true
exclude_patterns: [_build, _vendor, _ext, "**.ipynb_checkpoints", "**/__pycache__"]

execute:
  # cache: executed notebooks are kept in _build/.jupyter_cache/<budget>-<digest>, one
  # folder per budget and per digest of mgvn/, results/ and the requirements (set by
  # book/_ext/mgvn_book.py, which also executes the stale notebooks two at a time before
  # Sphinx reads them). A changed budget or library is a new folder: every page executes
  # and is re-read; a changed chapter executes alone.
  execute_notebooks: cache
  timeout: 1800
  allow_errors: false
  stderr_output: show

parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: jupyterlab

latex:
  latex_documents:
    targetname: mgvn.tex

sphinx:
  # book/_ext/mgvn_book.py: when book/_vendor exists (offline JavaScript written by
  # scripts/vendor_js.sh) it joins html_static_path, and nb_ipywidgets_js and
  # mathjax_path point at it. Vendored assets stay out of _static/, whose every
  # .js file jupyter-book adds to every page.
  local_extensions:
    mgvn_book: _ext
  extra_extensions:
    - sphinx_exercise
  config:
    nb_execution_raise_on_error: true
    nb_execution_show_tb: true
    nb_merge_streams: true
    nb_render_markdown_format: myst  # tables printed by cells render as tables
    html_show_sourcelink: false
    # ipywidgets 8 under MathJax 3 and the theme's Font Awesome: without these shims
    # (written into _vendor by scripts/vendor_js.sh) widgets on a page with maths do not
    # render and the Play button throws
    html_js_files:
      - ipywidgets-shims.js
