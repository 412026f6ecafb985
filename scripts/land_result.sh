#!/usr/bin/env bash
# Copy one result file that a run wrote in a frozen checkout into this repository and commit it alone
# (the extra-seed scripts of results/fig6 and results/fig7 and results/fig8/grid.sh land each run this way).
#
#   bash scripts/land_result.sh FROZEN RESULT_PATH MESSAGE     # RESULT_PATH relative to the repository root
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
FROZEN="$1" REL="$2" MESSAGE="$3"
[ -f "$FROZEN/$REL" ] || { echo "land_result: $FROZEN/$REL was not written" >&2; exit 1; }
mkdir -p "$(dirname "$REPO/$REL")"
cp "$FROZEN/$REL" "$REPO/$REL"
for i in 1 2 3 4 5 6; do  # another commit may hold the index for a moment
    ( cd "$REPO" && git add "$REL" && git commit -q -m "$MESSAGE" -- "$REL" ) && exit 0
    sleep 5
done
echo "land_result: could not commit $REL (it is copied into $REPO)" >&2
exit 1
