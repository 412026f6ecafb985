#!/usr/bin/env bash
# Install JupyterLab into the project's venv (.venv, or $MGVN_VENV) to read and run the chapters:
# the pinned JupyterLab, jupyterlab-myst and jupytext of requirements-lab.txt, and a settings file
# that makes a double-click on a chapter (book/chapters/*.md) open it as a notebook.
#
#   bash scripts/setup_lab.sh
#   MGVN_BUDGET=smoke .venv/bin/jupyter lab
#
# The settings file, jupyter/labconfig/default_setting_overrides.json, sets JupyterLab's default
# viewer of Markdown files to jupytext's "Jupytext Notebook". It is copied into the venv's
# etc/jupyter/labconfig/, so it holds for JupyterLab started from this venv only.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${MGVN_VENV:-$ROOT/.venv}"

bash "$ROOT/scripts/setup.sh"
"$VENV/bin/python" -m pip install --quiet -r "$ROOT/requirements-lab.txt"
mkdir -p "$VENV/etc/jupyter/labconfig"
cp "$ROOT/jupyter/labconfig/default_setting_overrides.json" "$VENV/etc/jupyter/labconfig/"
"$VENV/bin/jupyter" labextension list 2>&1 | grep -E "jupyterlab-myst|jupyterlab-jupytext" || true
echo "setup_lab: done; start it with: MGVN_BUDGET=smoke $VENV/bin/jupyter lab"
