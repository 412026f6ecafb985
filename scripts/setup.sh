#!/usr/bin/env bash
# Create or reuse the project's virtual environment (.venv) and install mgvn into it.
#
#   bash scripts/setup.sh          # quick no-op when nothing changed
#   MGVN_VENV=/elsewhere bash scripts/setup.sh
#   MGVN_EXTRAS= bash scripts/setup.sh   # without the optional extras (default: cluster, i.e. Ray)
#
# The install is skipped when a stamp in the venv matches the sha256 of
# requirements.txt + pyproject.toml + the extras and mgvn imports; delete .venv/.mgvn-setup-stamp
# (or the whole .venv) to force a reinstall.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${MGVN_VENV:-$ROOT/.venv}"
PY="$VENV/bin/python"
STAMP="$VENV/.mgvn-setup-stamp"
# Optional extras of pyproject.toml to install; "cluster" brings Ray, which its tests (tests/test_ray.py) need.
EXTRAS="${MGVN_EXTRAS-cluster}"
TARGET="$ROOT"
[ -n "$EXTRAS" ] && TARGET="$ROOT[$EXTRAS]"

if [ ! -x "$PY" ]; then
    echo "setup: creating virtual environment $VENV"
    python3 -m venv "$VENV"
fi

want="$( { cat "$ROOT/requirements.txt" "$ROOT/pyproject.toml"; echo "extras=$EXTRAS"; } | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && "$PY" -c "import mgvn" >/dev/null 2>&1; then
    echo "setup: $VENV is up to date"
    exit 0
fi

echo "setup: installing requirements into $VENV (a few minutes the first time)"
"$PY" -m pip install --quiet -r "$ROOT/requirements.txt"
"$PY" -m pip install --quiet -e "$TARGET"
"$PY" -c "import mgvn"
echo "$want" > "$STAMP"
echo "setup: done"
