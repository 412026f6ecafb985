"""The time of chapter 6's A3C, DQN and DQN+HER cells at a budget: their live runs and evaluations, as the chapter runs them.

    MGVN_BUDGET=book python benchmarks/bench_chapter6_baselines.py

Writes ``benchmarks/results/chapter6-baselines-<budget>.json`` (seconds per part, the scores, provenance).
Run it on an otherwise idle machine.
"""
import dataclasses, json, os, time
from pathlib import Path
import numpy as np, torch
import mgvn.budget
from mgvn.a3c import A3CConfig, train
from mgvn.baselines.dqn import DQNConfig, QPolicy
from mgvn.baselines.dqn import train as train_dqn
from mgvn.experiments import evaluate_scenes
from mgvn.runs import provenance
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room
torch.set_num_threads(2)
budget = mgvn.budget.current()
print(budget.describe())
rooms = [build_graph(small_room(4, 2, 0)), build_graph(small_room(3, 3, 1))]
live_cfg = A3CConfig(scenes=tuple(r.name for r in rooms), num_goals=2, method="invdm+mgcl", num_workers=1,
                     envs_per_worker=8, total_frames=budget.train_frames, checkpoint_every=10**9, threads_per_worker=2)
t = {}
t0 = time.time(); a3c_run = train(dataclasses.replace(live_cfg, method="a3c", multibranch=False, seed=0), scene=rooms, progress=False); t["a3c"] = time.time() - t0
dqn_frames = budget.train_frames // 8
dqn_cfg = DQNConfig(scenes=tuple(r.name for r in rooms), num_goals=2, num_envs=len(rooms), total_frames=dqn_frames,
                    learning_starts=dqn_frames // 10, buffer_size=dqn_frames, target_network_frequency=250,
                    checkpoint_every=10**9, threads_per_worker=2)
runs = {}
for m in ("dqn", "dqn+her"):
    t0 = time.time(); runs[m] = train_dqn(dataclasses.replace(dqn_cfg, method=m), scene=rooms, progress=False); t[m] = time.time() - t0
res = {}
for name, r, pol in (("a3c", a3c_run, None), ("dqn", runs["dqn"], QPolicy.make), ("dqn+her", runs["dqn+her"], QPolicy.make)):
    kw = {} if pol is None else {"policy": pol}
    t0 = time.time()
    overall, _ = evaluate_scenes(r.net, rooms, [r.goals_per_scene[x.name] for x in rooms], budget.eval_frames,
                                 budget.eval_episodes_per_goal, **kw)
    t["eval " + name] = time.time() - t0
    res[name] = {k: overall[k]["episodes_per_2000_frames"] for k in ("sampling", "greedy", "random", "oracle")}
out = {"budget": budget.name, "seconds": t, "total_s": sum(t.values()), "scores": res,
       "dqn_stats": {m: dict(r.stats) for m, r in runs.items()}, "loadavg_after": list(os.getloadavg()),
       "provenance": provenance()}
path = Path(__file__).resolve().parent / "results" / f"chapter6-baselines-{budget.name}.json"
path.write_text(json.dumps(out, indent=1, default=float) + "\n")
print(f"{sum(t.values()):.0f} s -> {path}")
