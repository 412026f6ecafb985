#!/bin/bash
# The pilot runs in order, one at a time, then the random-weights floor of the feature probe; run the whole
# script under the shared CPU lock:
#   flock /tmp/mgvn-cpu.lock bash results/pilot-fig8-learning/run_all.sh
# FRAMES (default 150000) per run; seed 20 (pilot.py). No run starts after STOP_AT (UTC HH:MM, default 03:42);
# a finished run is skipped by the runner.
cd "$(dirname "$0")/../.."
F=${FRAMES:-150000}
STOP=${STOP_AT:-03:42}
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
while read -r name method args; do
  [ -z "$name" ] && continue
  if [[ "$(date -u +%H:%M)" > "$STOP" ]]; then echo "== stop: past $STOP"; break; fi
  echo "== $name $method $args $(date -u +%H:%M:%S)"
  .venv/bin/python results/pilot-fig8-learning/pilot.py "$name" "$method" "$F" threads_per_worker=1 $args
done <<'RUNS'
loopmapper-default gen-a3c+loop+mapper
loopmapper-lr3x gen-a3c+loop+mapper lr=0.0021
loopmapper-ent0.1x gen-a3c+loop+mapper ent_coef=0.001
loopmapper-joint gen-a3c+loop+mapper aux_update=joint
a3c-default gen-a3c
a3c-lr3x gen-a3c lr=0.0021
a3c-ent0.1x gen-a3c ent_coef=0.001
a3c-ep500 gen-a3c max_episode_steps=500
loopmapper-ep500 gen-a3c+loop+mapper max_episode_steps=500
RUNS
if [[ ! "$(date -u +%H:%M)" > "$STOP" ]] && [ ! -f results/pilot-fig8-learning/probe-random-init.json ]; then
  .venv/bin/python results/pilot-fig8-learning/probe.py results/pilot-fig8-learning/probe-random-init.json random-init
fi
echo "== end $(date -u +%H:%M:%S)"
