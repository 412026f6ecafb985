"""Environment steps per second: one gymnasium env, the batched env, and rendering on the fly.

Run: ``.venv/bin/python benchmarks/bench_env.py [--scene Kitchen] [--renders 200]``

Every configuration steps a random policy and gathers what an agent sees each
step: the gymnasium envs return their observation dicts; the batched env calls
``observation()`` and ``goal_observation()`` every step; the on-the-fly row
renders the current view with :func:`mgvn.scenes.render_view` (the goal view
is rendered once per episode at most, so it is not charged). A frame is one
environment step. Numbers go to ``benchmarks/results/env.json`` with their
provenance; the ratio batched / on-the-fly is printed last.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import mgvn
from mgvn.envs import ENV_IDS, BatchedNavigation, NavigationEnv
from mgvn.scenes import load_scene, render_view

HERE = Path(__file__).resolve().parent


def best_rate(run, frames_per_call: int, min_seconds: float, repeats: int = 3) -> float:
    """Frames per second of ``run()`` (which steps ``frames_per_call`` frames): the best of ``repeats``
    timings of at least ``min_seconds`` each (best-of filters out other processes on a shared machine)."""
    rates = []
    for _ in range(repeats):
        calls, t0 = 0, time.perf_counter()
        while True:
            run()
            calls += 1
            dt = time.perf_counter() - t0
            if dt >= min_seconds:
                break
        rates.append(calls * frames_per_call / dt)
    return max(rates)


def bench_gym(env, seed: int, min_seconds: float) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.integers(0, 3, 1000)

    def run():
        for a in actions:
            obs, r, term, trunc, info = env.step(int(a))
            if term or trunc:
                env.reset()

    return best_rate(run, len(actions), min_seconds)


def bench_batched(scene, goals, num_envs: int, seed: int, min_seconds: float) -> float:
    env = BatchedNavigation(scene, goals, num_envs, seed=seed)
    actions = np.random.default_rng(seed).integers(0, 3, (64, num_envs))

    def run():
        for a in actions:
            env.step(a)
            obs = env.observation()  # (B, 84, 84, 3) uint8, gathered from the scene's table
            goal = env.goal_observation()
        assert obs.shape[0] == goal.shape[0] == num_envs

    return best_rate(run, actions.size, min_seconds)


def bench_render(scene, renders: int, seed: int) -> float:
    """Views per second of the ray caster along a random walk (one render per step)."""
    spec = scene.spec
    rng = np.random.default_rng(seed)
    s = int(rng.integers(scene.num_states))
    render_view(spec, tuple(scene.cells[s]), int(scene.headings[s]))  # warm-up
    t0 = time.perf_counter()
    for _ in range(renders):
        s = int(scene.transitions[s, rng.integers(3)])
        render_view(spec, tuple(scene.cells[s]), int(scene.headings[s]))
    return renders / (time.perf_counter() - t0)


def provenance() -> dict:
    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=HERE, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    cpu = None
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"git_commit": git("rev-parse", "HEAD"), "git_dirty": bool(git("status", "--porcelain", "--", "mgvn")),
            "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "python": platform.python_version(), "numpy": np.__version__, "gymnasium": gym.__version__,
            "mgvn": mgvn.__version__, "machine": {"platform": platform.platform(), "cpu": cpu,
                                                  "cpu_count": os.cpu_count(),
                                                  "load_average_1min": os.getloadavg()[0]}}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="Kitchen", choices=list(ENV_IDS))
    p.add_argument("--batch-sizes", default="1,16,64,256,1024")
    p.add_argument("--renders", type=int, default=200, help="views rendered on the fly")
    p.add_argument("--seconds", type=float, default=0.5, help="minimum time per timing")
    p.add_argument("--out", default=str(HERE / "results" / "env.json"))
    args = p.parse_args(argv)

    scene = load_scene(args.scene, 0)
    goals = scene.choose_goals(4, seed=0)
    rows = []  # (name, frames per second)
    rows.append((f"gym.make('{ENV_IDS[args.scene]}'), wrappers", bench_gym(gym.make(ENV_IDS[args.scene]), 0, args.seconds)))
    rows.append(("NavigationEnv, unwrapped", bench_gym(NavigationEnv(scene=scene, goals=goals), 0, args.seconds)))
    batched = {}
    for b in (int(v) for v in args.batch_sizes.split(",")):
        batched[b] = bench_batched(scene, goals, b, 0, args.seconds)
        rows.append((f"BatchedNavigation, B={b}, with observations", batched[b]))
    fly = bench_render(scene, args.renders, 0)
    rows.append((f"render_view on the fly ({args.renders} views)", fly))

    best_b = max(batched, key=batched.get)
    ratio = batched[best_b] / fly
    print(f"{scene.name}: {scene.num_states} states, observation table {scene.observations.nbytes / 1e6:.1f} MB")
    width = max(len(n) for n, _ in rows)
    print(f"{'configuration':<{width}}  {'steps/s':>12}")
    for name, rate in rows:
        print(f"{name:<{width}}  {rate:>12,.0f}")
    result = {"scene": scene.name, "num_states": scene.num_states, "goals": goals.tolist(),
              "steps_per_second": {name: rate for name, rate in rows},
              "batched_steps_per_second": {str(b): r for b, r in batched.items()},
              "on_the_fly_renders_per_second": fly, "best_batch_size": best_b, "ratio_batched_over_on_the_fly": ratio,
              "settings": vars(args), "provenance": provenance()}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    print(f"ratio batched (B={best_b}) / on-the-fly rendering: {ratio:,.0f}x")
    return result


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
