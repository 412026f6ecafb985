"""Training throughput: mgvn's trainer against Stable-Baselines3 A2C, side by side in one run.

Both train on the same scene with the same number of environments (16) and
rollout length (5): mgvn's synchronous learner with the paper's network
(Fig. 2), and SB3's A2C with its CnnPolicy on the observation and the goal
stacked as 6 channels. Prints mgvn's time split (environment, forward,
backward, optimizer), the network's FLOPs per frame against a measured
matrix-multiply rate, and the ratio mgvn / SB3 last.

    python benchmarks/bench_train.py [--frames 20000] [--scene Bathroom]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import mgvn
from mgvn.a3c import A3CConfig, Learner, SharedRMSprop, observation_tensor
from mgvn.envs import NavigationEnv
from mgvn.nets import MultigoalNet, count_flops_per_frame
from mgvn.scenes.graph import load_scene


class GoalStacked(gym.ObservationWrapper):
    """``Dict(observation, goal)`` -> one ``(84, 84, 6)`` image, for SB3's CnnPolicy."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0, 255, (84, 84, 6), np.uint8)

    def observation(self, obs):
        return np.concatenate([obs["observation"], obs["goal"]], axis=-1)


def bench_mgvn(scene, goals, frames: int, num_envs: int) -> dict:
    cfg = A3CConfig(scene=scene.category, num_workers=1, envs_per_worker=num_envs, method="a3c", seed=0)
    torch.manual_seed(0)
    net = MultigoalNet()
    sq = SharedRMSprop.make_state(list(net.parameters()))
    opt = SharedRMSprop(list(net.parameters()), sq, cfg.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps)
    learner = Learner(cfg, 0, scene, observation_tensor(scene), goals, net, opt)
    for _ in range(5):  # warm-up
        learner.rollout_and_update()
    learner.timing = {k: 0.0 for k in learner.timing}
    n, t0 = 0, time.perf_counter()
    while n < frames:
        n += learner.rollout_and_update()["frames"]
    wall = time.perf_counter() - t0
    return {"frames": n, "seconds": wall, "fps": n / wall, "split_s": dict(learner.timing)}


def bench_sb3(scene, goals, frames: int, num_envs: int) -> dict:
    from stable_baselines3 import A2C
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: GoalStacked(NavigationEnv(scene=scene, goals=goals)) for _ in range(num_envs)])
    model = A2C("CnnPolicy", venv, n_steps=5, seed=0, device="cpu", verbose=0,
                policy_kwargs={"normalize_images": True})
    model.learn(num_envs * 5 * 5)  # warm-up
    t0 = time.perf_counter()
    model.learn(frames, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    return {"frames": frames, "seconds": wall, "fps": frames / wall}


def matmul_gflops(n: int = 1024, reps: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n ** 3 * reps / (time.perf_counter() - t0) / 1e9


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="Bathroom")
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--envs", type=int, default=16)
    a = ap.parse_args(argv)
    torch.set_num_threads(os.cpu_count() or 1)
    scene = load_scene(a.scene, 0)
    goals = scene.choose_goals(4)
    ours = bench_mgvn(scene, goals, a.frames, a.envs)
    sb3 = bench_sb3(scene, goals, a.frames, a.envs)
    gf = matmul_gflops()
    flops = count_flops_per_frame(MultigoalNet())
    # a training frame costs about 3x its forward FLOPs (forward + backward) plus goal encodings
    train_flops = 3 * flops
    print(f"scene {scene.name}, {a.envs} environments, t_max 5, {a.frames:,} frames each")
    print(f"{'trainer':40s}{'frames/s':>12s}")
    print(f"{'mgvn (paper network, synchronous)':40s}{ours['fps']:12,.0f}")
    print(f"{'Stable-Baselines3 A2C (CnnPolicy, 6 ch)':40s}{sb3['fps']:12,.0f}")
    tot = sum(ours["split_s"].values())
    print("mgvn time split: " + ", ".join(f"{k} {100 * v / tot:.0f}%" for k, v in ours["split_s"].items()))
    print(f"network: {flops / 1e6:.2f} MFLOP per acting frame, ~{train_flops / 1e6:.1f} MFLOP per training frame; "
          f"matmul {gf:.1f} GFLOP/s -> compute limit ~{gf * 1e9 / train_flops:,.0f} frames/s; "
          f"mgvn reaches {100 * ours['fps'] * train_flops / (gf * 1e9):.0f}% of it")
    ratio = ours["fps"] / sb3["fps"]
    out = {"scene": scene.name, "envs": a.envs, "frames": a.frames, "mgvn": ours, "sb3": sb3, "ratio": ratio,
           "matmul_gflops": gf, "flops_per_frame": flops,
           "provenance": {"commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
                          "torch": torch.__version__, "numpy": np.__version__, "mgvn": mgvn.__version__,
                          "python": sys.version.split()[0], "machine": platform.platform(), "cpus": os.cpu_count(),
                          "loadavg": os.getloadavg(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}
    path = Path(__file__).parent / "results" / "train.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")
    print(f"ratio mgvn / SB3 A2C: {ratio:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
