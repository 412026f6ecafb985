"""Pilot: which RMSProp setting lets TdVN leave the random level on the tiny room.

Zhu et al.'s code steps TdVN with TensorFlow's RMSProp, epsilon 0.1 inside the square
root. With that setting a run of this world's tiny room stayed at the random level;
this pilot measures three settings side by side, each for two seeds on the 48-state
``small_room(4, 3, 0)`` with 2 goals, 16 environments, 60,000 frames, 1 torch thread:

- ``code``: Zhu et al.'s optimizer (epsilon 0.1 inside the root) on the binary reward;
- ``code-shaped``: the same on Zhu et al.'s shaped reward (``SHAPED_REWARD``);
- ``a3c``: the optimizer of this library's A3C (epsilon 1e-5 outside the root) on the binary reward.

Each run is scored by the paper's metric (episodes per 2000 frames, 20,000 frames) for
the greedy and the sampling policy, beside the random walk and the shortest path.

    python scripts/pilot_tdvn_optimizer.py [--out results/pilot-tdvn-optimizer] [--frames 60000] [--seeds 0 1]

One JSON file per run (skipped when it exists), with its configuration and provenance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from mgvn.a3c import A3CConfig
from mgvn.baselines.tdvn import SHAPED_REWARD, ZHU_OPTIMIZER, TdVNConfig, TdVNPolicy, train
from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_frames
from mgvn.runs import provenance
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room

A3C_OPTIMIZER = {"rmsprop_eps": A3CConfig.rmsprop_eps, "eps_inside_sqrt": A3CConfig.eps_inside_sqrt}
VARIANTS = {"code": ZHU_OPTIMIZER, "code-shaped": {**ZHU_OPTIMIZER, **SHAPED_REWARD}, "a3c": A3C_OPTIMIZER}
EVAL_FRAMES = 20_000


def run(variant: str, seed: int, frames: int, room) -> dict:
    cfg = dataclasses.replace(TdVNConfig(scene="Small", num_goals=2, total_frames=frames, checkpoint_every=10 ** 9,
                                         threads_per_worker=1, seed=seed), **VARIANTS[variant])
    grad_norms, entropies = [], []

    def record(f, stats, net):
        grad_norms.append(stats["grad_norm"])
        entropies.append(stats["entropy"])

    t0 = time.perf_counter()
    r = train(cfg, scene=room, progress=False, callback=record)
    wall = time.perf_counter() - t0
    goals = r.goals
    tenths = lambda xs: [float(np.mean(x)) for x in np.array_split(np.asarray(xs, dtype=float), 10)]  # noqa: E731
    return {"variant": variant, "changes": VARIANTS[variant], "seed": seed, "frames": int(r.frames),
            "config": dataclasses.asdict(cfg), "room": "small_room(4, 3, 0)", "goals": [int(g) for g in goals],
            "train_wall_time_s": wall, "eval_frames": EVAL_FRAMES,
            "random": evaluate_frames(room, RandomPolicy(), goals, EVAL_FRAMES),
            "oracle": evaluate_frames(room, ShortestPathPolicy(room), goals, EVAL_FRAMES),
            "greedy": evaluate_frames(room, TdVNPolicy(r.net, room, True), goals, EVAL_FRAMES),
            "sampled": evaluate_frames(room, TdVNPolicy(r.net, room, False), goals, EVAL_FRAMES),
            "curve": [int(x) for x in r.curve], "curve_by_tenth": tenths(r.curve),
            "grad_norm_by_tenth": tenths(grad_norms), "entropy_by_tenth": tenths(entropies),
            "provenance": provenance()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/pilot-tdvn-optimizer")
    ap.add_argument("--frames", type=int, default=60_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=list(VARIANTS))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    room = build_graph(small_room(4, 3, 0))
    for seed in a.seeds:
        for variant in a.variants:
            path = out / f"{variant}_seed{seed}.json"
            if path.exists():
                continue
            res = run(variant, seed, a.frames, room)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(res, indent=1))
            tmp.replace(path)
            print(f"{path.name}: greedy {res['greedy']:.1f}, sampled {res['sampled']:.1f} "
                  f"(random {res['random']:.1f}, oracle {res['oracle']:.1f}) in {res['train_wall_time_s']:.0f} s",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
