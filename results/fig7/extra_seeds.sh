#!/usr/bin/env bash
# Seed 3 for the runs of claim C6c (multibranch with 2, 3 and 4 scenes against the one-scene run,
# 4 goals per scene): `python -m mgvn claims` reports C6c inconclusive at 3 seeds and 4 seeds
# deciding it at the observed spread, for 4 more runs (about 0.8 hours of training at the stored
# runs' speeds). One run at a time, from a frozen checkout (FROZEN, a clean worktree of this
# repository), each result committed as it lands.
#
#   FROZEN=/tmp/mgvn-grid bash results/fig7/extra_seeds.sh
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
FROZEN="${FROZEN:?a clean checkout to run from}"
PY="$REPO/.venv/bin/python"
LOCK="${MGVN_CPU_LOCK:-/tmp/mgvn-cpu.lock}"
SEED=3
# the grid options of each run (fig7 lists one run per call here), then its file name
# (the four-scene run first: its network is also the trained agent chapter 6 shows, results/agents/)
RUNS="--goals 4 --scaling --models multibranch|Bathroom+Bedroom+Kitchen+LivingRoom-s0_4goals_invdm+mgcl_multibranch
--goals --scaling 1 --models single-branch|Bathroom-s0_4goals_invdm+mgcl_single-branch
--goals --scaling 2 --models multibranch|Bathroom+Bedroom-s0_4goals_invdm+mgcl_multibranch
--goals --scaling 3 --models multibranch|Bathroom+Bedroom+Kitchen-s0_4goals_invdm+mgcl_multibranch"
while IFS='|' read -r opts stem; do
    name="${stem}_seed${SEED}.json"
    [ -f "$REPO/results/fig7/$name" ] && continue
    # shellcheck disable=SC2086  # opts is a list of options
    ( cd "$FROZEN" && flock "$LOCK" "$PY" -m mgvn fig7 --out results/fig7 $opts \
          --first-seed "$SEED" --seeds 1 --workers 2 --envs-per-worker 8 )
    bash "$REPO/scripts/land_result.sh" "$FROZEN" "results/fig7/$name" "fig7: $stem seed $SEED (C6c)"
done <<< "$RUNS"
