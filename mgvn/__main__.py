"""Command line: ``python -m mgvn {train,evaluate,fig6,scene} ...`` (``--help`` on each)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path


def _add_config_args(p: argparse.ArgumentParser) -> None:
    from .a3c import METHODS, A3CConfig
    from .nets import MultigoalNet

    d = A3CConfig()
    p.add_argument("--scene", default=d.scene, help="Bathroom, Bedroom, LivingRoom or Kitchen")
    p.add_argument("--scene-seed", type=int, default=d.scene_seed)
    p.add_argument("--num-goals", type=int, default=d.num_goals)
    p.add_argument("--method", default=d.method, choices=list(METHODS))
    p.add_argument("--frames", type=int, default=d.total_frames, help="total training frames")
    p.add_argument("--workers", type=int, default=d.num_workers, help="1 = synchronous, reproducible")
    p.add_argument("--envs-per-worker", type=int, default=d.envs_per_worker)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--rmsprop-eps", type=float, default=d.rmsprop_eps)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--invdm-coef", type=float, default=d.invdm_coef, help="weight of the InvDM loss (Eq. 5)")
    p.add_argument("--init", default=d.init, choices=list(MultigoalNet.INITS), help="network initialisation")
    p.add_argument("--global-clip", action="store_true", help="clip the whole gradient at once, not per part")
    p.add_argument("--threads", type=int, default=d.threads_per_worker, help="torch threads per worker (0: cores / workers)")


def _config(a) -> "A3CConfig":
    from .a3c import A3CConfig

    return A3CConfig(scene=a.scene, scene_seed=a.scene_seed, num_goals=a.num_goals, method=a.method,
                     total_frames=a.frames, num_workers=a.workers, envs_per_worker=a.envs_per_worker, lr=a.lr,
                     rmsprop_eps=a.rmsprop_eps, seed=a.seed, checkpoint_every=a.checkpoint_every,
                     invdm_coef=a.invdm_coef, init=a.init, clip_per_part=not a.global_clip,
                     threads_per_worker=a.threads)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mgvn", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train one agent and write its result file (resumable)")
    _add_config_args(t)
    t.add_argument("--out", default="runs", help="directory for the result JSON and the checkpoint")
    t.add_argument("--eval-frames", type=int, default=20_000)
    e = sub.add_parser("evaluate", help="evaluate a checkpoint: paper metric, success rate, SPL")
    e.add_argument("checkpoint")
    e.add_argument("--frames", type=int, default=20_000)
    e.add_argument("--episodes-per-goal", type=int, default=20)
    g = sub.add_parser("fig6", help="run (or continue) the Fig. 6 grid")
    g.add_argument("--out", default="results/fig6")
    g.add_argument("--seeds", type=int, default=3)
    g.add_argument("--frames", type=json.loads, default=None,
                   help='frames per scene as JSON, e.g. \'{"Bathroom": 200000}\' (default: mgvn.experiments.FIG6_FRAMES)')
    g.add_argument("--scenes", nargs="*", default=None)
    g.add_argument("--goals", nargs="*", type=int, default=None)
    g.add_argument("--methods", nargs="*", default=None)
    g.add_argument("--parallel", type=int, default=1, help="runs at once (local processes)")
    g.add_argument("--workers", type=int, default=2)
    g.add_argument("--envs-per-worker", type=int, default=8)
    g.add_argument("--invdm-coef", type=float, default=None,
                   help="weight of the InvDM loss (Eq. 5) for every run (default: A3CConfig's); "
                        "a grid with another weight needs its own --out, since runs are skipped by name")
    h = sub.add_parser("diagnose", help="train one agent and trace its features' health (one JSON file)")
    _add_config_args(h)
    h.add_argument("--every", type=int, default=8000, help="frames between rows of the trace")
    h.add_argument("--out", default="results/diagnostics")
    h.add_argument("--name", default=None, help="file name without .json (default: from the configuration)")
    s = sub.add_parser("scene", help="build (and cache) a scene and print its summary")
    s.add_argument("category")
    s.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    if a.cmd == "train":
        from .experiments import run_one

        cfg = _config(a)
        path = run_one(cfg, a.out, eval_frames=a.eval_frames, progress=True)
        r = json.loads(Path(path).read_text())
        print(f"wrote {path}")
        print(json.dumps(r["final_eval"], indent=1))
    elif a.cmd == "evaluate":
        from .a3c import A3CConfig, load_checkpoint
        from .envs import resolve_goals
        from .experiments import _finite, evaluate_policy
        from .nets import MultigoalNet
        from .scenes.graph import load_scene

        d = load_checkpoint(a.checkpoint)
        fields = {f.name for f in dataclasses.fields(A3CConfig)}
        raw = {k: v for k, v in json.loads(d["config"]).items() if k in fields}
        raw["goals"] = tuple(raw["goals"]) if raw.get("goals") else None
        cfg = A3CConfig(**raw)
        net = MultigoalNet()
        net.load_state_dict(d["model"])
        scene = load_scene(cfg.scene, cfg.scene_seed)
        goals = resolve_goals(scene, cfg.goals, cfg.num_goals, cfg.goal_seed)
        print(json.dumps(_finite(evaluate_policy(net, scene, goals, a.frames, a.episodes_per_goal)), indent=1))
    elif a.cmd == "fig6":
        from .experiments import FIG6_FRAMES, LocalExecutor, fig6_grid, run_grid

        kw = {}
        if a.invdm_coef is not None:
            kw["invdm_coef"] = a.invdm_coef
        if a.scenes:
            kw["scenes"] = a.scenes
        if a.goals:
            kw["goal_counts"] = a.goals
        if a.methods:
            kw["methods"] = a.methods
        cfgs = fig6_grid(a.frames or FIG6_FRAMES, seeds=range(a.seeds), num_workers=a.workers,
                         envs_per_worker=a.envs_per_worker, **kw)
        paths = run_grid(cfgs, a.out, LocalExecutor(a.parallel))
        print(f"{len(paths)} results in {a.out}")
    elif a.cmd == "diagnose":
        import time

        from .diagnostics import trace_training
        from .experiments import _write_json_atomic, provenance, run_name

        cfg = _config(a)
        cfg.validate()
        name = a.name or (f"{run_name(cfg)}_{cfg.init}-init_" + ("per-part" if cfg.clip_per_part else "global") +
                          "-clip" + (f"_invdm{cfg.invdm_coef:g}" if cfg.use_invdm else ""))
        t0 = time.time()
        rows = trace_training(cfg, a.every, progress=True)
        path = Path(a.out) / f"{name}.json"
        _write_json_atomic(path, {"name": name, "config": dataclasses.asdict(cfg), "every_frames": a.every,
                                  "trace": rows, "wall_time_s": time.time() - t0, "provenance": provenance()})
        print(f"trace of {len(rows)} rows in {path}")
    elif a.cmd == "scene":
        from .scenes.graph import load_scene

        sc = load_scene(a.category, a.seed, progress=True)
        print(f"{sc.name}: {sc.num_states} states, {len(sc.goal_candidates)} goal candidates, "
              f"diameter {int(sc.distances.max())} actions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
