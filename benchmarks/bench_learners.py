"""Frames per second of every learner of Fig. 7, side by side in one run, at the grid's settings.

Each learner trains in the four scenes at once with 4 goals per scene, as the Fig. 7 grid
runs it (:func:`mgvn.experiments.fig7_grid`): InvDM+MgCl (single-branch and multibranch)
and A3C and ICM with 2 asynchronous workers of 8 environments, DQN and DQN+HER with one
environment per scene, TdVN with one synchronous learner of 16 environments. Each
measurement is a fresh process; the learners take turns, ``--repeats`` rounds, so that drift
on the machine hits all alike. Frames per second are counted from the first 10% of the
frames (start-up, warm-up) to the end; for DQN and DQN+HER from their first gradient step
(frame 10,000, ``learning_starts``), since acting alone before it runs several times
faster, and they train at least 20,000 frames. Run it with nothing else on the cores.
(The stored ``learners.json``, measured at commit ``89f6594``, counted DQN from frame
2,000 of 20,000, so 8,000 of its 18,000 measured frames had no gradient step: its DQN
and DQN+HER speeds are too high. It stays as it is, since the Fig. 7 grid's frames were
sized from it: ``mgvn.experiments.FIG7_BASELINE_FRAMES``.)

    python benchmarks/bench_learners.py [--frames 20000] [--repeats 2] [--methods ...]

Writes ``benchmarks/results/learners-latest.json`` (``--out``; ``learners.json`` is the
sizing measurement above). ``dqn (default Adam)`` is DQN with torch's
per-tensor Adam instead of the fused one it trains with (``mgvn.baselines.dqn.ADAM_FUSED``),
the reference for what that choice saves:

    python benchmarks/bench_learners.py --methods dqn "dqn (default Adam)" --out benchmarks/results/dqn-adam.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# (label, fig7 method, fig7 model)
LEARNERS = (("invdm+mgcl single-branch", "invdm+mgcl", "single-branch"),
            ("invdm+mgcl multibranch", "invdm+mgcl", "multibranch"),
            ("a3c", "a3c", "single-branch"),
            ("icm", "icm", "single-branch"),
            ("dqn", "dqn", "single-branch"),
            ("dqn+her", "dqn+her", "single-branch"),
            ("tdvn", "tdvn", "single-branch"),
            ("dqn (default Adam)", "dqn", "single-branch"))
DEFAULT_ADAM = "dqn (default Adam)"  # the one learner not in the default list: a reference, not a Fig. 7 method
DQN_MIN_FRAMES = 20_000  # DQN's learning starts at 10,000 frames: 10,000 frames with gradient steps measured

# Runs in a fresh process; prints one JSON line.
_TRAIN_FPS = textwrap.dedent("""
    import dataclasses, json, sys, time
    from mgvn.experiments import fig7_grid
    from mgvn.runner import learner_for
    import mgvn.baselines.dqn
    method, model, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
    mgvn.baselines.dqn.ADAM_FUSED = sys.argv[4] == "fused"
    cfg = fig7_grid(frames={4: frames}, seeds=(0,), goal_counts=(4,), scaling=(), models=(model,),
                    methods=(method,))[0]
    cfg = dataclasses.replace(cfg, checkpoint_every=10**9)
    marks = []
    spec = learner_for(cfg)
    t0 = time.perf_counter()
    spec.train(cfg, progress=False, callback=lambda f, s, net: marks.append((time.perf_counter(), f)))
    # DQN: from its first gradient step on (before it, acting alone runs several times faster)
    start = next(m for m in marks if m[1] >= max(frames // 10, getattr(cfg, "learning_starts", 0)))
    end = marks[-1]
    print(json.dumps({"learner": spec.name, "fps": (end[1] - start[1]) / (end[0] - start[0]),
                      "frames": end[1] - start[1], "seconds": end[0] - start[0],
                      "process_seconds": time.perf_counter() - t0}))
""")


def _run(method: str, model: str, frames: int, adam: str = "fused") -> dict:
    out = subprocess.run([sys.executable, "-c", _TRAIN_FPS, method, model, str(frames), adam], cwd=ROOT,
                         capture_output=True, text=True, check=False,
                         env={**os.environ, "PYTHONPATH": str(ROOT), "MGVN_PROGRESS": "0"})
    if out.returncode != 0:
        raise RuntimeError(f"{method} ({model}) failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20_000, help="training frames per measurement")
    ap.add_argument("--repeats", type=int, default=2, help="rounds over the learners (their mean is reported)")
    ap.add_argument("--methods", nargs="+", default=[label for label, _, _ in LEARNERS if label != DEFAULT_ADAM],
                    choices=[label for label, _, _ in LEARNERS])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "learners-latest.json"))
    a = ap.parse_args(argv)
    chosen = [x for x in LEARNERS if x[0] in a.methods]
    runs: dict[str, list[dict]] = {label: [] for label, _, _ in chosen}
    for r in range(a.repeats):
        for label, method, model in chosen:
            frames = max(a.frames, DQN_MIN_FRAMES) if method.startswith("dqn") else a.frames
            res = _run(method, model, frames, "default" if label == DEFAULT_ADAM else "fused")
            runs[label].append(res)
            print(f"round {r + 1}: {label:26s} {res['fps']:7.0f} frames/s ({res['frames']:,} frames, "
                  f"{res['seconds']:.1f} s)", flush=True)
    summary = {label: {"fps_mean": float(np.mean([x["fps"] for x in rs])),
                       "fps_each": [round(x["fps"], 1) for x in rs]} for label, rs in runs.items()}
    base = summary.get("a3c", {}).get("fps_mean")
    print("\nlearner                     frames/s   vs A3C")
    for label, s in summary.items():
        ratio = f"{s['fps_mean'] / base:6.2f}x" if base else "   n/a"
        print(f"{label:26s} {s['fps_mean']:9.0f}   {ratio}")
    if "dqn" in summary and DEFAULT_ADAM in summary:
        print(f"\ndqn, fused Adam over default Adam: {summary['dqn']['fps_mean'] / summary[DEFAULT_ADAM]['fps_mean']:.2f}x")
    payload = {"benchmark": "learners", "frames": a.frames, "repeats": a.repeats, "summary": summary, "runs": runs,
               "cpu_count": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
               "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                        text=True).stdout.strip(),
               "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(payload, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
