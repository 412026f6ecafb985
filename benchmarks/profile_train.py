"""Where one actor-learner's time goes, at the Fig. 6 configuration (8 environments, t_max 5, 1 thread).

Each asynchronous worker of a Fig. 6 run is one :class:`mgvn.a3c.Learner` on one
torch thread; this profiles that learner alone, in-process, so the operator table
is not blurred by process start-up or Hogwild. Prints frames/s, the wall-clock split
per phase (the learner's own ``timing``) and the ``torch.profiler`` operator table.

    python benchmarks/profile_train.py --method a3c --scene Bathroom [--rollouts 300] [--out FILE]
    python benchmarks/profile_train.py --method invdm+mgcl --scene Bathroom+Bedroom+Kitchen+LivingRoom --multibranch
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

import mgvn.a3c
from mgvn.a3c import A3CConfig, Learner, SharedRMSprop, observation_tensor
from mgvn.nets import MultigoalNet
from mgvn.scenes.graph import load_scene


def make_learner(method: str, scene_name: str, envs: int, num_goals: int = 4, multibranch: bool = False):
    """One learner as :func:`mgvn.a3c.train` builds it; ``scene_name``: a scene, or several joined by ``+`` (Fig. 7)."""
    names = scene_name.split("+")
    several = len(names) > 1
    cfg = A3CConfig(scene=names[0], scenes=tuple(names) if several else None, multibranch=multibranch,
                    num_goals=num_goals, num_workers=1, envs_per_worker=envs, method=method, seed=0)
    if several:  # the scenes as one SceneSet, every scene's goals in global ids (as train() prepares them)
        scene, goals = mgvn.a3c._prepare_scene_set(cfg, None)
    else:
        scene = load_scene(names[0], 0)
        goals = scene.choose_goals(num_goals)
    torch.manual_seed(0)
    net = MultigoalNet(branches=cfg.num_branches) if several else MultigoalNet()
    if hasattr(mgvn.a3c, "flatten_parameters_"):  # as train() builds its shared model (absent in older trainers)
        mgvn.a3c.flatten_parameters_(net)
    params = list(net.parameters())
    if hasattr(mgvn.a3c, "make_optimizers"):  # the InvDM's own statistics where the update is separate
        invdm_sq = SharedRMSprop.make_state(params) if mgvn.a3c.separate_invdm(cfg) else None
        opt, invdm_opt = mgvn.a3c.make_optimizers(cfg, params, SharedRMSprop.make_state(params), invdm_sq)
        return Learner(cfg, 0, scene, observation_tensor(scene), goals, net, opt, invdm_optimizer=invdm_opt)
    opt = SharedRMSprop(params, SharedRMSprop.make_state(params), cfg.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps)
    return Learner(cfg, 0, scene, observation_tensor(scene), goals, net, opt)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="a3c")
    ap.add_argument("--scene", default="Bathroom",
                    help="a scene, or several joined by + (e.g. Bathroom+Bedroom+Kitchen+LivingRoom, as Fig. 7)")
    ap.add_argument("--multibranch", action="store_true", help="the multibranch network of Fig. 7 (several scenes)")
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--rollouts", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rows", type=int, default=25)
    ap.add_argument("--out", default=None, help="write the numbers and the table here (JSON)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.multibranch and "+" not in a.scene:
        ap.error("--multibranch needs several scenes (--scene A+B...)")
    learner = make_learner(a.method, a.scene, a.envs, multibranch=a.multibranch)
    for _ in range(20):  # warm-up
        learner.rollout_and_update()
    learner.timing = {k: 0.0 for k in learner.timing}
    n, t0 = 0, time.perf_counter()
    for _ in range(a.rollouts):
        n += learner.rollout_and_update()["frames"]
    wall = time.perf_counter() - t0
    split = {k: v / wall for k, v in learner.timing.items()}
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        for _ in range(min(100, a.rollouts)):
            learner.rollout_and_update()
    averages = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    profiled = min(100, a.rollouts)
    total_us = sum(e.self_cpu_time_total for e in averages)
    rows = [{"op": e.key, "self_ms_per_rollout": e.self_cpu_time_total / 1e3 / profiled,
             "calls_per_rollout": e.count / profiled, "share": e.self_cpu_time_total / total_us}
            for e in averages[:max(a.rows, 15)]]
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=a.rows)
    model = " (multibranch)" if a.multibranch else ""
    print(f"{a.method}{model} on {a.scene}, {a.envs} environments, {a.threads} thread(s): {n / wall:,.0f} frames/s")
    print("split of wall time: " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in split.items())
          + f", other {100 * (1 - sum(split.values())):.0f}%")
    print(table)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        import mgvn

        Path(a.out).write_text(json.dumps({"method": a.method, "scene": a.scene, "multibranch": a.multibranch, "envs": a.envs, "threads": a.threads,
                                           "rollouts": a.rollouts, "fps": n / wall, "ms_per_rollout": 1e3 * wall / a.rollouts,
                                           "split": split, "operators": rows, "table": table,
                                           "mgvn_file": mgvn.__file__, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                           "torch": torch.__version__}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
