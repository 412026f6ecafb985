#!/usr/bin/env bash
# The Fig. 8 grid where the models learn their training rooms (results/pilot-fig8-learning/README.md: the
# frames rule, MgCl, the learner), one run per command from a frozen checkout (FROZEN, a clean worktree of
# this repository), each result committed as it lands. LANE of LANES: this process runs every LANES-th run
# of the list, so two lanes share the two cores (one torch thread each) without sharing a run.
#
#   FROZEN=/tmp/mgvn-grid bash results/fig8/grid.sh 0 2 & FROZEN=/tmp/mgvn-grid bash results/fig8/grid.sh 1 2
#
# The list (rooms, method, seed, MgCl) is GRID below; frames per number of rooms are FRAMES (F(k) of the
# pilots), environments ENVS. A run whose result is stored is skipped; a killed run resumes from its
# checkpoint in FROZEN.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
FROZEN="${FROZEN:?a clean checkout to run from}"
LANE="${1:?lane (0-based)}" LANES="${2:?number of lanes}"
PY="$REPO/.venv/bin/python"
ENVS="${ENVS:-64}"
declare -A FRAMES=([4]="${F4:?F(4), the 4-room pilot plateau}")
[ -n "${F8:-}" ] && FRAMES[8]="$F8"
[ -n "${F12:-}" ] && FRAMES[12]="$F12"
[ -n "${F16:-}" ] && FRAMES[16]="$F16"
METHODS="gen-a3c+loop+mapper gen-a3c gen-a3c+invdm gen-a3c+loop gen-a3c+mapper"
GRID=""
for seed in 0 1 2; do for m in $METHODS; do GRID+="4 $m $seed mgcl"$'\n'; done; done  # the 4-room cell first
for seed in 0 1 2; do for m in $METHODS; do GRID+="4 $m $seed plain"$'\n'; done; done  # the paper's models beside it
for k in 8 12 16; do
    [ -n "${FRAMES[$k]:-}" ] || continue  # a room count without its pilot's F(k) is not run
    for seed in 0 1 2; do for m in $METHODS; do GRID+="$k $m $seed mgcl"$'\n'; done; done
done
i=0
while read -r rooms method seed kind; do
    [ -n "$rooms" ] || continue
    mine=$(( i % LANES )); i=$(( i + 1 ))
    [ "$mine" -eq "$LANE" ] || continue
    suffix=""; flag=""
    if [ "$kind" = mgcl ]; then suffix="_mgcl"; flag="--mgcl"; fi
    name="rooms${rooms}_5goals_${method}${suffix}_seed${seed}.json"
    [ -f "$REPO/results/fig8/$name" ] && continue
    ( cd "$FROZEN" && "$PY" -m mgvn fig8 --out results/fig8 --rooms "$rooms" --methods "$method" --first-seed "$seed" \
          --seeds 1 --frames "${FRAMES[$rooms]}" --envs "$ENVS" $flag --threads 1 )
    bash "$REPO/scripts/land_result.sh" "$FROZEN" "results/fig8/$name" "fig8: $rooms rooms $method $kind seed $seed"
done <<< "$GRID"
