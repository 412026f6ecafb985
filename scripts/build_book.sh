#!/usr/bin/env bash
# Set up, then build the whole HTML book with every chapter executed.
#
#   bash scripts/build_book.sh                    # MGVN_BUDGET=book (the default)
#   MGVN_BUDGET=smoke bash scripts/build_book.sh  # every chapter in under a minute
#   MGVN_BUDGET=full  bash scripts/build_book.sh  # the sizes of the stored results
#   MGVN_BOOK_JOBS=1 bash scripts/build_book.sh   # chapters one at a time (default: 2)
#   bash scripts/build_book.sh --all              # re-read every page (extra jupyter-book arguments)
#
# Executed chapters are cached in book/_build/.jupyter_cache/<budget>-<digest> (the digest
# of mgvn/, results/, requirements.txt and pyproject.toml; book/_ext/mgvn_book.py): a
# rebuild executes only the chapters whose code changed, and a change of budget or of the
# library executes and re-reads every chapter. Stale chapters execute two at a time.
#
# Warnings are errors (-W) and a failing cell fails the build
# (nb_execution_raise_on_error in book/_config.yml).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${MGVN_VENV:-$ROOT/.venv}"
cd "$ROOT"

bash "$ROOT/scripts/setup.sh"
if [ -f "$ROOT/scripts/vendor_js.sh" ]; then
    # offline copies of the widget manager, require.js and MathJax into book/_vendor
    bash "$ROOT/scripts/vendor_js.sh"
fi

export MGVN_BUDGET="${MGVN_BUDGET:-book}"
echo "build_book: MGVN_BUDGET=$MGVN_BUDGET"
start=$(date +%s)
# No --all: Sphinx re-reads the pages whose source changed, and every page when the
# cache key (budget, library) changed; the cache spares the execution of unchanged ones.
"$VENV/bin/jupyter-book" build "$ROOT/book" -W --keep-going "$@"
echo "build_book: built in $(( $(date +%s) - start )) s at MGVN_BUDGET=$MGVN_BUDGET"
echo "build_book: open $ROOT/book/_build/html/index.html"
