#!/usr/bin/env bash
# Set up, then run the whole test suite (including the book build at MGVN_BUDGET=smoke).
#
#   bash scripts/test.sh                 # everything
#   bash scripts/test.sh -m "not book"   # extra arguments go to pytest
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${MGVN_VENV:-$ROOT/.venv}"
cd "$ROOT"

bash "$ROOT/scripts/setup.sh"

# The browser tests drive headless Chromium; install Debian's when we can.
if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "test: installing chromium (Debian) for the browser tests"
        if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null; then
            echo "test: warning: could not install chromium; browser tests will skip or fail" >&2
        fi
    else
        echo "test: warning: chromium is not installed (and we are not root to apt-get it)" >&2
    fi
fi

# exec: pytest's exit status is this script's exit status
exec "$VENV/bin/python" -m pytest "$ROOT/tests" "$@"
