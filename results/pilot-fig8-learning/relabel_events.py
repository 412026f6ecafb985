"""How many reward events a relabelling (MgCl, Sec. III-D) would add in Fig. 8's training rooms.

    python results/pilot-fig8-learning/relabel_events.py [FRAMES] [OUT.json]

The uniform random walk (what today's near-uniform policies are) on the training environments of a
4-room run (``GeneralisationConfig(rooms=4, envs=16, seed=20)``: the same rooms, targets, starts and
5,000-step cap, :class:`mgvn.envs.MultiSceneNavigation`) for FRAMES frames (default 100,000):
arrivals at the episode's own target (the only reward the learner gets) against arrivals at
another target of the same room (a step into that target's state from another state), each of
which MgCl would turn into a reward for that target.
"""
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from mgvn.envs import MultiSceneNavigation
from mgvn.generalisation.train import GeneralisationConfig, room_set
from mgvn.runs import provenance

frames = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
out = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent / "relabel_events.json"
cfg = GeneralisationConfig(rooms=4, envs=16, seed=20)
t0 = time.time()
scene_set, _, goals = room_set(cfg)
env = MultiSceneNavigation(scene_set, goals, cfg.envs, seed=cfg.seed, max_episode_steps=cfg.max_episode_steps)
targets = np.asarray(env.goals).ravel()  # every room's targets, global ids
rng = np.random.default_rng(cfg.seed)
prev = env.state.copy()
own = np.zeros(scene_set.num_scenes, np.int64)
other = np.zeros(scene_set.num_scenes, np.int64)
for _ in range(frames // cfg.envs):
    st = env.step(rng.integers(0, 3, size=cfg.envs))
    arrived = np.isin(st.state, targets) & ~st.terminated & (st.state != prev)
    own += np.bincount(env.scene_of_env[st.terminated], minlength=len(own))
    other += np.bincount(env.scene_of_env[arrived], minlength=len(other))
    prev = st.state.copy()
rep = {"frames": frames - frames % cfg.envs, "config": {"rooms": cfg.rooms, "envs": cfg.envs, "seed": cfg.seed,
       "num_goals": cfg.num_goals, "goal_seed": cfg.goal_seed, "max_episode_steps": cfg.max_episode_steps},
       "policy": "uniform random walk",
       "own_target_arrivals": int(own.sum()), "other_target_arrivals": int(other.sum()),
       "ratio": float(other.sum() / max(1, own.sum())),
       "per_room": {n: {"own": int(a), "other": int(b)} for n, a, b in zip(scene_set.names, own, other)},
       "wall_time_s": time.time() - t0, "command": " ".join(sys.argv), "provenance": provenance()}
tmp = out.with_suffix(".json.tmp")
tmp.write_text(json.dumps(rep, indent=1))
os.replace(tmp, out)
print(json.dumps({k: rep[k] for k in ("frames", "own_target_arrivals", "other_target_arrivals", "ratio", "per_room")}))
