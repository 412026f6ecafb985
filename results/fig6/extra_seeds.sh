#!/usr/bin/env bash
# Seeds 3 and 4 for the Fig. 6 cells where two more seeds would decide an inconclusive comparison
# at the observed spread (mgvn.claims: seeds_to_resolve <= 5). One run at a time, from a frozen
# checkout (FROZEN, a clean worktree of this repository), each result committed as it lands.
#
#   FROZEN=/tmp/mgvn-grid bash results/fig6/extra_seeds.sh
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
FROZEN="${FROZEN:?a clean checkout to run from}"
PY="$REPO/.venv/bin/python"
LOCK="${MGVN_CPU_LOCK:-/tmp/mgvn-cpu.lock}"
# scene goals method, in the order of the cells' cost (cheapest to decide first), seed 3 then seed 4
RUNS="Bedroom 4 mgcl
Bedroom 4 invdm+mgcl
Kitchen 2 mgcl
Kitchen 2 invdm+mgcl
Bedroom 4 invdm
Bedroom 4 a3c
LivingRoom 4 mgcl
LivingRoom 4 invdm+mgcl"
for seed in 3 4; do
    while read -r scene goals method; do
        name="${scene}-s0_${goals}goals_${method}_seed${seed}.json"
        [ -f "$REPO/results/fig6/$name" ] && continue
        ( cd "$FROZEN" && flock "$LOCK" "$PY" -m mgvn fig6 --out results/fig6 --scenes "$scene" --goals "$goals" \
              --methods "$method" --first-seed "$seed" --seeds 1 --workers 2 --envs-per-worker 8 )
        bash "$REPO/scripts/land_result.sh" "$FROZEN" "results/fig6/$name" "fig6: $scene $goals goals $method seed $seed"
    done <<< "$RUNS"
done
