#!/usr/bin/env bash
# Set up, then build the whole HTML book with every chapter executed.
#
#   bash scripts/build_book.sh                    # MGVN_BUDGET=book (the default)
#   MGVN_BUDGET=smoke bash scripts/build_book.sh  # every chapter in under a minute
#   MGVN_BUDGET=full  bash scripts/build_book.sh  # the sizes of the stored results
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
# --all: Sphinx re-reads (so re-executes) only pages whose source changed, but the
# outputs also depend on MGVN_BUDGET and on the library: always execute every page.
"$VENV/bin/jupyter-book" build "$ROOT/book" --all -W --keep-going
echo "build_book: built in $(( $(date +%s) - start )) s at MGVN_BUDGET=$MGVN_BUDGET"
echo "build_book: open $ROOT/book/_build/html/index.html"
