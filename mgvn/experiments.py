"""The paper's figures as grids of runs, and a resumable runner for them.

Each (configuration, seed) run writes its own JSON result file: the learning
curve (episodes per 2000 frames against frames), the final evaluation of the
trained policy, the goals, the configuration, and provenance (git commit,
package versions, machine, wall time). Rerunning a grid skips finished runs;
an interrupted run resumes from its checkpoint. Runs are handed to an
*executor*: :class:`LocalExecutor` runs them in local processes; another
backend (a cluster) only has to provide the same ``run_all`` method.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import datetime as dt
import json
import multiprocessing
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .a3c import METHODS, A3CConfig, NetworkPolicy, train
from .evaluation import RandomPolicy, ShortestPathPolicy, evaluate_episodes, evaluate_frames
from .scenes.graph import load_scene

FIG6_SCENES = ("Bathroom", "Bedroom", "Kitchen", "LivingRoom")
FIG6_GOALS = (2, 4)
FIG6_METHODS = tuple(METHODS)
# Training frames per scene for the stored full-budget grid (see results/fig6/README.md).
FIG6_FRAMES = {"Bathroom": 300_000, "Bedroom": 600_000, "LivingRoom": 600_000, "Kitchen": 900_000}


def provenance() -> dict:
    """Where and with what a result was produced."""
    import gymnasium
    import torch

    from . import __version__

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "mgvn"], cwd=root,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    return {"commit": commit, "library_modified": dirty, "mgvn": __version__, "python": sys.version.split()[0],
            "torch": torch.__version__, "numpy": np.__version__, "gymnasium": gymnasium.__version__,
            "machine": {"node": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count()},
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")}


def run_name(cfg: A3CConfig) -> str:
    return f"{cfg.scene}-s{cfg.scene_seed}_{cfg.num_goals}goals_{cfg.method}_seed{cfg.seed}"


def _finite(x):
    """NaN (e.g. the mean length of no successful episode) becomes null: strict JSON."""
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _write_json_atomic(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_finite(payload), indent=1, allow_nan=False))
    os.replace(tmp, path)


def evaluate_policy(result_net, scene, goals, frames: int, episodes_per_goal: int, seed: int = 12345) -> dict:
    """Greedy and sampling evaluation of a trained network, beside random and oracle."""
    out = {}
    for name, greedy in (("greedy", True), ("sampling", False)):
        ep = evaluate_episodes(scene, NetworkPolicy(result_net, scene, greedy), goals, episodes_per_goal, seed=seed)
        out[name] = {"episodes_per_2000_frames": evaluate_frames(scene, NetworkPolicy(result_net, scene, greedy), goals,
                                                                 frames, seed=seed), **ep.summary()}
    out["random"] = {"episodes_per_2000_frames": evaluate_frames(scene, RandomPolicy(), goals, frames, seed=seed)}
    out["oracle"] = {"episodes_per_2000_frames": evaluate_frames(scene, ShortestPathPolicy(scene), goals, frames, seed=seed)}
    return out


def run_one(cfg: A3CConfig, out_dir: str | Path, eval_frames: int = 20_000, eval_episodes_per_goal: int = 20,
            progress: bool = False) -> Path:
    """Train and evaluate one run; write ``<out_dir>/<run_name>.json``; skip if it exists.

    The checkpoint ``<out_dir>/checkpoints/<run_name>.pt`` lets a killed run
    resume; it is removed once the result is written.
    """
    import torch

    out_dir = Path(out_dir)
    path = out_dir / f"{run_name(cfg)}.json"
    if path.exists():
        return path
    ckpt = out_dir / "checkpoints" / f"{run_name(cfg)}.pt"
    t0 = time.time()
    res = train(cfg, checkpoint=ckpt, progress=progress)
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // max(1, cfg.num_workers)))
    scene = load_scene(cfg.scene, cfg.scene_seed)
    evaluation = evaluate_policy(res.net, scene, res.goals, eval_frames, eval_episodes_per_goal)
    stats = {k: v for k, v in res.stats.items() if k != "episode_lengths"}
    payload = {"name": run_name(cfg), "config": dataclasses.asdict(cfg), "seed": cfg.seed,
               "goals": res.goals.tolist(), "curve_frames": res.curve_frames.tolist(), "curve": res.curve.tolist(),
               "frames": res.frames, "train_wall_time_s": res.wall_time, "wall_time_s": time.time() - t0,
               "final_eval": evaluation, "train_stats": stats, "provenance": provenance()}
    _write_json_atomic(path, payload)
    if ckpt.exists():
        ckpt.unlink()
    return path


def _run_job(args) -> str:
    cfg, out_dir, eval_frames, eval_eps = args
    return str(run_one(cfg, out_dir, eval_frames, eval_eps))


class LocalExecutor:
    """Runs jobs in up to ``max_parallel`` local processes (1: in this process, one after another)."""

    def __init__(self, max_parallel: int = 1):
        self.max_parallel = max(1, int(max_parallel))

    def run_all(self, jobs: Sequence[tuple], fn=_run_job) -> list[str]:
        if self.max_parallel == 1:
            return [fn(j) for j in jobs]
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(self.max_parallel, mp_context=ctx) as pool:
            return list(pool.map(fn, jobs))


def fig6_grid(frames: dict[str, int], seeds: Iterable[int] = (0, 1, 2), scenes: Sequence[str] = FIG6_SCENES,
              goal_counts: Sequence[int] = FIG6_GOALS, methods: Sequence[str] = FIG6_METHODS,
              **overrides) -> list[A3CConfig]:
    """The configurations of Fig. 6: scenes x goal counts x methods x seeds.

    ``frames`` gives the training frames per scene; ``overrides`` set any
    other :class:`A3CConfig` field for every run.
    """
    out = []
    # seeds outermost: a grid cut short still has every cell for the first seeds
    for seed in seeds:
        for scene in scenes:
            for k in goal_counts:
                for method in methods:
                    cfg = A3CConfig(scene=scene, num_goals=k, method=method, seed=seed,
                                    total_frames=int(frames[scene]), **overrides)
                    cfg.validate()
                    out.append(cfg)
    return out


def run_grid(configs: Sequence[A3CConfig], out_dir: str | Path, executor=None, eval_frames: int = 20_000,
             eval_episodes_per_goal: int = 20) -> list[str]:
    """Run every configuration whose result file is missing; return all result paths."""
    out_dir = Path(out_dir)
    todo = [c for c in configs if not (out_dir / f"{run_name(c)}.json").exists()]
    executor = executor or LocalExecutor(1)
    executor.run_all([(c, out_dir, eval_frames, eval_episodes_per_goal) for c in todo])
    return [str(out_dir / f"{run_name(c)}.json") for c in configs]


def load_results(out_dir: str | Path) -> list[dict]:
    """Every result file under ``out_dir`` (not its checkpoints)."""
    return [json.loads(p.read_text()) for p in sorted(Path(out_dir).glob("*.json"))]


def curves_by_method(results: Sequence[dict], scene: str, num_goals: int, smooth: int = 5) -> dict:
    """``method -> (frames (T,), curves (S, T))`` for one Fig. 6 panel, truncated to the shortest run.

    ``smooth`` averages each curve over that many consecutive 2000-frame windows.
    """
    out = {}
    for method in FIG6_METHODS:
        rs = [r for r in results if r["config"]["scene"] == scene and r["config"]["num_goals"] == num_goals
              and r["config"]["method"] == method]
        if not rs:
            continue
        n = min(len(r["curve"]) for r in rs)
        c = np.array([r["curve"][:n] for r in rs], dtype=float)
        if smooth > 1 and n >= smooth:
            kernel = np.ones(smooth) / smooth
            c = np.array([np.convolve(row, kernel, mode="valid") for row in c])
        frames = np.array(rs[0]["curve_frames"][:n])[smooth - 1:] if smooth > 1 and n >= smooth else np.array(rs[0]["curve_frames"][:n])
        out[method] = (frames, c)
    return out
