"""Training throughput at the Fig. 6 configuration: this trainer, a reference commit's, and SB3 A2C, in one run.

For ``a3c`` and ``invdm+mgcl`` on the Bathroom and the Kitchen (4 goals), both
trainers run ``mgvn.a3c.train`` with 2 asynchronous workers of 8 environments
each (``t_max`` 5), each in a fresh process: the reference from a temporary git
worktree of ``--reference`` (default ``dedf44b``, the trainer before the speed
work), this one from this checkout, on the same machine and venv, alternating
so that drift hits both alike. Frames per second are counted between the first
10% of the frames (start-up, warm-up) and the end. Stable-Baselines3's A2C
(CnnPolicy on observation and goal stacked as 6 channels, 16 environments,
``n_steps`` 5) runs beside them. Then one stored-configuration run end to end
(``run_one``: Bathroom, 4 goals, MgCl, 300,000 frames, evaluation included) with
each trainer. The compute limit is the matrix-multiply rate measured in the
same run on all cores, over the network's FLOPs per trained frame (3x the
acting FLOPs, for forward and backward). Ratios are printed last.

    python benchmarks/bench_train.py [--frames 40000] [--reference dedf44b] [--no-full-run]

Writes ``benchmarks/results/train.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
METHODS = ("a3c", "invdm+mgcl")
SCENES = ("Bathroom", "Kitchen")

# Runs in a fresh process with PYTHONPATH set to the trainer's checkout; prints one JSON line.
_TRAIN_FPS = textwrap.dedent("""
    import json, sys, time
    import mgvn, mgvn.a3c
    from mgvn.a3c import A3CConfig, train
    scene, method, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
    cfg = A3CConfig(scene=scene, num_goals=4, method=method, total_frames=frames, num_workers=2,
                    envs_per_worker=8, seed=0, checkpoint_every=10**9)
    marks = []
    train(cfg, progress=False, callback=lambda f, s, net: marks.append((time.perf_counter(), f)))
    start = next(m for m in marks if m[1] >= frames // 10)
    end = marks[-1]
    print(json.dumps({"fps": (end[1] - start[1]) / (end[0] - start[0]), "frames": end[1] - start[1],
                      "seconds": end[0] - start[0], "mgvn_file": mgvn.a3c.__file__}))
""")

_FULL_RUN = textwrap.dedent("""
    import json, sys, tempfile, time
    import mgvn.a3c
    from mgvn.a3c import A3CConfig
    from mgvn.experiments import run_one
    cfg = A3CConfig(scene="Bathroom", num_goals=4, method="mgcl", total_frames=300_000, num_workers=2,
                    envs_per_worker=8, seed=0)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        path = run_one(cfg, out)
        wall = time.perf_counter() - t0
        r = json.load(open(path))
    print(json.dumps({"wall_s": wall, "train_wall_time_s": r["train_wall_time_s"], "frames": r["frames"],
                      "mgvn_file": mgvn.a3c.__file__}))
""")


def _run(code: str, root: Path, *args) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=root, env=env, capture_output=True,
                         text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"benchmark process failed in {root}:\n{out.stderr[-3000:]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not result["mgvn_file"].startswith(str(root)):
        raise RuntimeError(f"imported {result['mgvn_file']}, not the trainer in {root}")
    return result


def bench_sb3(scene_name: str, frames: int, num_envs: int = 16) -> dict:
    import gymnasium as gym
    from stable_baselines3 import A2C
    from stable_baselines3.common.vec_env import DummyVecEnv

    from mgvn.envs import NavigationEnv
    from mgvn.scenes.graph import load_scene

    class GoalStacked(gym.ObservationWrapper):
        """``Dict(observation, goal)`` -> one ``(84, 84, 6)`` image, for SB3's CnnPolicy."""

        def __init__(self, env):
            super().__init__(env)
            self.observation_space = gym.spaces.Box(0, 255, (84, 84, 6), np.uint8)

        def observation(self, obs):
            return np.concatenate([obs["observation"], obs["goal"]], axis=-1)

    scene = load_scene(scene_name, 0)
    goals = scene.choose_goals(4)
    venv = DummyVecEnv([lambda: GoalStacked(NavigationEnv(scene=scene, goals=goals)) for _ in range(num_envs)])
    model = A2C("CnnPolicy", venv, n_steps=5, seed=0, device="cpu", verbose=0, policy_kwargs={"normalize_images": True})
    model.learn(num_envs * 5 * 5)  # warm-up
    t0 = time.perf_counter()
    model.learn(frames, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    return {"frames": frames, "seconds": wall, "fps": frames / wall}


def matmul_gflops(n: int = 1024, reps: int = 20) -> float:
    """Matrix-multiply rate on all of torch's threads (the compute limit's), after a warm-up, best of 3 blocks."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(5):
        a @ b
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(reps):
            a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n ** 3 * reps / best / 1e9


def _git(*args, cwd=ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40_000, help="training frames per throughput measurement")
    ap.add_argument("--repeats", type=int, default=2, help="measurements of each trainer per cell (their mean is reported)")
    ap.add_argument("--sb3-frames", type=int, default=10_000)
    ap.add_argument("--reference", default="dedf44b", help="the commit whose trainer is the reference")
    ap.add_argument("--no-full-run", action="store_true", help="skip the two 300,000-frame end-to-end runs")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "train.json"))
    a = ap.parse_args(argv)
    torch.set_num_threads(os.cpu_count() or 1)
    from mgvn.nets import MultigoalNet, count_flops_per_frame

    train_flops = 3 * count_flops_per_frame(MultigoalNet())  # forward + backward per trained frame
    reference_commit = _git("rev-parse", a.reference)
    with tempfile.TemporaryDirectory(prefix="mgvn-reference-") as tmp:
        ref_root = Path(tmp) / "worktree"
        _git("worktree", "add", "--detach", str(ref_root), reference_commit)
        try:
            trainers = {"reference": ref_root, "this": ROOT}
            fps: dict = {}
            for rep in range(a.repeats):
                for scene in SCENES:
                    for method in METHODS:
                        for name in ("reference", "this")[::1 if rep % 2 == 0 else -1]:  # alternate who goes first
                            r = _run(_TRAIN_FPS, trainers[name], scene, method, a.frames)
                            fps.setdefault((name, scene, method), []).append(r)
                            print(f"{name:10s} {scene:9s} {method:11s} {r['fps']:8,.0f} frames/s", flush=True)
            full = {}
            if not a.no_full_run:
                for name in ("reference", "this"):
                    full[name] = _run(_FULL_RUN, trainers[name])
                    print(f"{name:10s} stored-configuration run: {full[name]['wall_s']:.0f} s", flush=True)
        finally:
            _git("worktree", "remove", "--force", str(ref_root))
    sb3 = {scene: bench_sb3(scene, a.sb3_frames) for scene in SCENES}
    gflops = matmul_gflops()
    limit = gflops * 1e9 / train_flops

    print(f"\nFig. 6 configuration: 2 workers x 8 environments, t_max 5, 4 goals; {a.frames:,} frames per measurement, "
          f"mean of {a.repeats}")
    print(f"compute limit: matmul {gflops:.0f} GFLOP/s on {os.cpu_count()} cores / {train_flops / 1e6:.1f} MFLOP "
          f"per trained frame = {limit:,.0f} frames/s")
    print(f"{'scene':10s}{'method':12s}{'reference':>11s}{'this':>9s}{'SB3 A2C':>9s}{'speed-up':>10s}"
          f"{'/ SB3':>8s}{'of limit':>10s}")
    rows = []
    for scene in SCENES:
        for method in METHODS:
            ref = float(np.mean([r["fps"] for r in fps[("reference", scene, method)]]))
            new = float(np.mean([r["fps"] for r in fps[("this", scene, method)]]))
            row = {"scene": scene, "method": method, "reference_fps": ref, "fps": new, "sb3_fps": sb3[scene]["fps"],
                   "speedup": new / ref, "ratio_sb3": new / sb3[scene]["fps"], "fraction_of_limit": new / limit}
            rows.append(row)
            print(f"{scene:10s}{method:12s}{ref:11,.0f}{new:9,.0f}{sb3[scene]['fps']:9,.0f}{row['speedup']:9.2f}x"
                  f"{row['ratio_sb3']:7.2f}x{100 * row['fraction_of_limit']:9.0f}%")
    if full:
        ratio = full["this"]["wall_s"] / full["reference"]["wall_s"]
        print(f"stored-configuration run (Bathroom, 4 goals, MgCl, 300,000 frames, evaluation included): "
              f"{full['reference']['wall_s']:.0f} s -> {full['this']['wall_s']:.0f} s, {ratio:.2f} of the reference")
    out = {"config": {"workers": 2, "envs_per_worker": 8, "t_max": 5, "num_goals": 4, "frames": a.frames,
                      "repeats": a.repeats, "sb3_frames": a.sb3_frames},
           "reference_commit": reference_commit, "rows": rows, "full_run": full, "sb3": sb3,
           "matmul_gflops": gflops, "train_flops_per_frame": train_flops, "compute_limit_fps": limit,
           "raw": {"|".join(k): v for k, v in fps.items()},
           "provenance": {"commit": _git("rev-parse", "HEAD"), "library_modified": bool(_git("status", "--porcelain",
                                                                                              "--untracked-files=no", "mgvn")),
                          "torch": torch.__version__, "numpy": np.__version__, "python": sys.version.split()[0],
                          "machine": platform.platform(), "cpus": os.cpu_count(), "loadavg": os.getloadavg(),
                          "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
