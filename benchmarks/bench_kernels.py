"""How fast the trainer could be with nothing but the network's own kernels, at its batch sizes.

One A3C learner of the Fig. 6 configuration (8 environments, ``t_max`` 5, 4 goals, one
torch thread, as each asynchronous worker runs) does, per rollout of 40 frames:

- **act**: 6 forward passes without gradients at a batch of 8 (5 steps and the bootstrap
  value), after encoding the 4 goal images once;
- **learn**: one forward pass with gradients over the 40 views and the goals, the LSTM
  unrolled over the 5 steps, and its backward pass;
- **step**: the per-part gradient clip and one RMSProp step over all parameters;
- **sync**: the copy of the shared weights into the learner's network.

This times exactly those calls of :class:`mgvn.nets.MultigoalNet`, in a loop on random
inputs, with no environment, sampling, indexing or bookkeeping: a floor on the
trainer's time per rollout with these kernels and this schedule. Beside it, the
FLOP rate each part reaches, against the large matrix multiply (1024 x 1024, all cores)
that ``bench_train.py`` uses for its compute limit, measured here in the same run; and
the best fraction of that limit two workers could reach with these kernels, if they
shared the two cores perfectly. Last, the whole learner (:func:`profile_train.make_learner`,
A3C on the Bathroom, or on the first ``--branches`` scenes) in the same run, to show
how much of its time is spent beside the network.

    python benchmarks/bench_kernels.py [--branches 4] [--repeats 200] [--out FILE]

``--branches 4``: the multibranch network of Fig. 7 (the samples spread evenly over the
branches, as in the trainer's batches). Writes ``benchmarks/results/kernels.json``
(``kernels-4branches.json`` with ``--branches 4``) unless ``--out`` is given.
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

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mgvn.a3c import SharedRMSprop, a3c_losses, clip_grad_norm_by_part  # noqa: E402
from mgvn.flatparams import flatten_gradients_, flatten_parameters_  # noqa: E402
from mgvn.nets import NUM_ACTIONS, MultigoalNet, count_flops_per_frame  # noqa: E402

from bench_train import matmul_gflops  # noqa: E402 (this folder; the compute limit's rate)
from profile_train import make_learner  # noqa: E402 (this folder)

T, B, G = 5, 8, 4  # t_max, environments per learner, goals


def per_call_seconds(fn, repeats: int) -> float:
    """Median over 5 blocks of ``repeats // 5`` calls, after a warm-up."""
    for _ in range(10):
        fn()
    blocks = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(max(1, repeats // 5)):
            fn()
        blocks.append((time.perf_counter() - t0) / max(1, repeats // 5))
    return sorted(blocks)[2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--branches", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.branches < 1 or B % a.branches:
        ap.error(f"--branches must divide the {B} environments evenly")
    gflops = matmul_gflops()
    torch.set_num_threads(1)  # one asynchronous worker's thread
    gflops_one_thread = matmul_gflops()
    torch.manual_seed(0)
    net = MultigoalNet(branches=a.branches)
    params = list(net.parameters())
    flat_p, flat_g = flatten_parameters_(net), flatten_gradients_(net)
    opt = SharedRMSprop(params, SharedRMSprop.make_state(params), 7e-4, 0.99, 1e-5)
    scene = None if a.branches == 1 else net.route(torch.arange(B) % a.branches)
    steps = None if a.branches == 1 else net.route((torch.arange(B) % a.branches).expand(T, -1))
    views = None if a.branches == 1 else net.route(torch.cat([(torch.arange(B) % a.branches).repeat(T),
                                                             torch.arange(G) % a.branches]))
    goal_scene = None if a.branches == 1 else net.route(torch.arange(G) % a.branches)
    x = torch.rand(T * B + G, 3, 84, 84)  # the encoder's inputs, as the trainer precomputes them
    actions = torch.randint(NUM_ACTIONS, (T, B))
    returns = torch.randn(T, B)
    h0 = net.initial_state(B)

    @torch.no_grad()
    def act():
        f_goals = net.encoder(x[T * B:], goal_scene)
        h, c = h0
        for t in range(T + 1):  # 5 steps and the bootstrap value
            f_s = net.encoder(x[t * B:(t + 1) * B] if t < T else x[:B], scene)
            h, c = net.recur(f_s, (h, c))
            net.heads(net.h_a(f_s, f_goals[torch.arange(B) % G], scene), h, scene)

    def learn():
        f = net.encoder(x, views)
        features, goal_features = f[:T * B].view(T, B, -1), f[T * B:]
        h, c = h0
        hs = []
        for t in range(T):
            h, c = net.recur(features[t], (h, c))
            hs.append(h)
        logits, values = net.heads(net.h_a(features, goal_features[torch.arange(B) % G].expand(T, -1, -1), steps),
                                   torch.stack(hs), steps)
        pl, vl, en = a3c_losses(logits, values, actions, returns)
        flat_g.zero_()
        ((pl + 0.5 * vl - 0.01 * en) / (T * B)).backward()

    def step():
        clip_grad_norm_by_part(net, 0.5)
        with torch.no_grad():
            snapshot = flat_p.clone()
        opt.step([p.grad for p in params])
        with torch.no_grad():
            flat_p.copy_(snapshot)  # keep the weights where they were: every repeat does the same work

    def copy_only():
        with torch.no_grad():
            snapshot = flat_p.clone()
            flat_p.copy_(snapshot)

    learn()
    per_step = count_flops_per_frame(net)
    flops_act = per_step * B * (T + 1) + G * (count_flops_per_frame(net, 1.0) - per_step)  # steps, then the goals
    flops_learn = 3 * per_step * T * B  # forward and backward (bench_train's count)
    shared = flat_p.clone()  # the shared model a worker copies at the start of each rollout

    def sync():
        with torch.no_grad():
            flat_p.copy_(shared)

    parts = {"sync": sync, "act": act, "learn": learn, "step": step}
    seconds = {k: per_call_seconds(fn, a.repeats) for k, fn in parts.items()}
    seconds["step"] -= per_call_seconds(copy_only, a.repeats)  # the restore is not part of the step
    rollout_s = sum(seconds.values())
    # the whole learner beside it, in the same run: A3C on the Bathroom, or on the four scenes with branches
    scenes = "Bathroom" if a.branches == 1 else "+".join(["Bathroom", "Bedroom", "Kitchen", "LivingRoom"][:a.branches])
    learner = make_learner("a3c", scenes, B, num_goals=G, multibranch=a.branches > 1)
    for _ in range(20):
        learner.rollout_and_update()
    t0, n = time.perf_counter(), 0
    for _ in range(a.repeats):
        n += learner.rollout_and_update()["frames"]
    learner_fps = n / (time.perf_counter() - t0)
    train_flops = 3 * count_flops_per_frame(MultigoalNet())
    limit = gflops * 1e9 / train_flops
    floor_fps = 2 * T * B / rollout_s  # two workers, each on its own core, sharing nothing
    flops = {"sync": 0, "act": flops_act, "learn": flops_learn, "step": 0}
    print(f"MultigoalNet, {a.branches} branch(es), {sum(p.numel() for p in params) / 1e6:.2f}M parameters; "
          f"one thread, a rollout of {T} x {B} frames")
    for k, s in seconds.items():
        rate = (f", {flops[k] / s / 1e9:.0f} GFLOP/s ({flops[k] / s / 1e9 / gflops_one_thread:.0%} of one thread's "
                "matmul)") if flops[k] else ""
        print(f"  {k:6s} {1e3 * s:7.2f} ms{rate}")
    print(f"  rollout {1e3 * rollout_s:.2f} ms: {T * B / rollout_s:,.0f} frames/s per learner")
    print(f"the whole learner (a3c on {scenes}): {learner_fps:,.0f} frames/s, {learner_fps * rollout_s / (T * B):.0%} "
          "of its kernels' speed")
    print(f"matmul {gflops:.0f} GFLOP/s on {os.cpu_count()} cores ({gflops_one_thread:.0f} on one thread); limit {limit:,.0f} frames/s "
          f"({train_flops / 1e6:.1f} MFLOP per trained frame)")
    print(f"two workers with these kernels alone: at most {floor_fps:,.0f} frames/s = {floor_fps / limit:.0%} of the limit")
    out = Path(a.out) if a.out else ROOT / "benchmarks" / "results" / ("kernels.json" if a.branches == 1
                                                                     else f"kernels-{a.branches}branches.json")
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "branches": a.branches, "parameters": sum(p.numel() for p in params), "t_max": T, "envs": B, "goals": G,
        "repeats": a.repeats, "seconds_per_rollout": seconds, "flops_per_rollout": flops,
        "kernel_fps_per_learner": T * B / rollout_s, "learner_scenes": scenes, "learner_fps": learner_fps, "kernel_fps_two_workers": floor_fps,
        "matmul_gflops": gflops, "matmul_gflops_one_thread": gflops_one_thread, "train_flops_per_frame": train_flops, "compute_limit_fps": limit,
        "fraction_of_limit": floor_fps / limit,
        "provenance": {"commit": commit, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                       "torch": torch.__version__, "python": platform.python_version(), "cpus": os.cpu_count(),
                       "loadavg": os.getloadavg()}}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
