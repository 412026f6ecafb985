"""The Fig. 8 learner batched against the stepwise one, side by side in one run; and their learning per frame.

``train(cfg, implementation="stepwise")`` is the learner the stored Fig. 8 grid ran
(:func:`mgvn.generalisation.train._rollout`, :func:`~mgvn.generalisation.train.update`);
``"batched"`` runs the same equations with the targets' half of the first pair layer taken once
per rollout, the non-recurrent layers over the whole rollout, the input projections computed while
acting reused by the update, flat parameters and gradients, and the loop labels from one table.
Both train in the same 4 training rooms (seed 0 of each category, 5 targets each) with the same
model and seed, in this process, taking turns (the order flips every round), so that drift on the
machine hits both alike. Frames per second are counted from the first 10% of the frames to the end.
``--envs`` adds the batched learner with more environments than the grid's 16: that changes what
is learned (fewer, larger updates per frame), which ``--learning`` checks.

    python benchmarks/bench_gen_learner.py [--frames 20000] [--repeats 3] [--envs 16 32]
    python benchmarks/bench_gen_learner.py --learning [--frames 200000] [--seed 11] [--envs 16 32]

Writes ``benchmarks/results/gen-learner.json`` (speed) or ``gen-learner-learning.json``
(``--learning``: the training-room score, episodes per 2000 frames, against frames, of each
learner on one pilot seed outside the grid's 0-2); run it with nothing else on the cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mgvn.generalisation.train import GeneralisationConfig, load_room, train  # noqa: E402
from mgvn.runs import provenance  # noqa: E402

METHODS = ("gen-a3c", "gen-a3c+loop+mapper")
GRID_ENVS = GeneralisationConfig().envs


def _learners(envs: list[int], mgcl: bool = False) -> list[tuple[str, str, int]]:
    """``(label, implementation, envs)``: the stepwise and batched learners at the grid's envs, then batched at more.

    With ``mgcl`` the stepwise learner (which has no MgCl) is left out and the batched learners relabel."""
    out = [] if mgcl else [(f"stepwise, {GRID_ENVS} envs", "stepwise", GRID_ENVS)]
    out.append((f"batched, {GRID_ENVS} envs", "batched", GRID_ENVS))
    return out + [(f"batched, {e} envs", "batched", e) for e in envs if e != GRID_ENVS]


def _measure(cfg: GeneralisationConfig, rooms, implementation: str) -> dict:
    marks = []
    t0 = time.perf_counter()
    res = train(cfg, progress=False, rooms=rooms, implementation=implementation,
                callback=lambda f, s, net: marks.append((time.perf_counter(), f)))
    start = next(m for m in marks if m[1] >= cfg.total_frames // 10)
    end = marks[-1]
    return {"fps": (end[1] - start[1]) / (end[0] - start[0]), "frames": end[1] - start[1],
            "seconds": end[0] - start[0], "process_seconds": time.perf_counter() - t0, "curve": res.curve.tolist(),
            "stats": res.stats}


def _learner_files_modified() -> bool:
    out = subprocess.run(["git", "status", "--porcelain", "mgvn/generalisation", "benchmarks/bench_gen_learner.py"],
                         cwd=ROOT, capture_output=True, text=True)
    return bool(out.stdout.strip())


def speed(a) -> dict:
    rooms = [load_room(n) for n in GeneralisationConfig(rooms=4).scenes]
    learners = _learners(a.envs, a.mgcl)
    runs = {m: {label: [] for label, _, _ in learners} for m in a.methods}
    for r in range(a.repeats):
        for method in a.methods:
            order = learners if r % 2 == 0 else learners[::-1]
            for label, impl, envs in order:
                cfg = GeneralisationConfig(method=method, rooms=4, envs=envs, total_frames=a.frames, seed=a.seed,
                                           checkpoint_every=0, threads_per_worker=a.threads, mgcl=a.mgcl)
                m = _measure(cfg, rooms, impl)
                m.pop("curve"), m.pop("stats")
                runs[method][label].append(m)
                print(f"round {r + 1}: {method:20s} {label:20s} {m['fps']:7.0f} frames/s", flush=True)
    base = learners[0][0]
    summary = {}
    for method, per in runs.items():
        fps = {label: [x["fps"] for x in xs] for label, xs in per.items()}
        # each round's ratio is of two measurements taken next to each other
        summary[method] = {label: {"fps_mean": float(np.mean(v)), "fps_each": [round(x, 1) for x in v],
                                   "ratio_to_baseline": float(np.mean(v) / np.mean(fps[base])),
                                   "ratio_each_round": [round(x / y, 3) for x, y in zip(v, fps[base])]}
                           for label, v in fps.items()}
    print(f"\nmethod               learner              frames/s   vs {base}")
    for method, per in summary.items():
        for label, s in per.items():
            print(f"{method:20s} {label:20s} {s['fps_mean']:8.0f}   {s['ratio_to_baseline']:5.2f}x")
    return {"benchmark": "gen-learner", "rooms": list(GeneralisationConfig(rooms=4).scenes), "frames": a.frames,
            "mgcl": a.mgcl, "baseline": base,
            "repeats": a.repeats, "seed": a.seed, "fps_counted_from": a.frames // 10, "summary": summary,
            "runs": runs}


def learning(a) -> dict:
    rooms = [load_room(n) for n in GeneralisationConfig(rooms=4).scenes]
    method = a.methods[-1]
    out = {}
    for label, impl, envs in _learners(a.envs):
        cfg = GeneralisationConfig(method=method, rooms=4, envs=envs, total_frames=a.frames, seed=a.seed,
                                   checkpoint_every=0, threads_per_worker=a.threads)
        m = _measure(cfg, rooms, impl)
        out[label] = {"implementation": impl, "envs": envs, "config": dataclasses.asdict(cfg), **m}
        c = np.asarray(m["curve"])
        print(f"{label:20s} {m['fps']:7.0f} frames/s; episodes per 2000 frames, mean of each 20,000: "
              f"{[round(float(x), 1) for x in c[:len(c) // 10 * 10].reshape(-1, 10).mean(1)]}", flush=True)
    return {"benchmark": "gen-learner-learning", "method": method, "rooms": list(GeneralisationConfig(rooms=4).scenes),
            "seed": a.seed, "frames": a.frames, "frames_per_window": 2000, "learners": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learning", action="store_true", help="the pilot of learning per frame instead of the speed")
    ap.add_argument("--frames", type=int, default=None, help="frames per run (speed: 20,000; --learning: 200,000)")
    ap.add_argument("--repeats", type=int, default=3, help="rounds over the learners (speed)")
    ap.add_argument("--seed", type=int, default=None, help="speed: 0; --learning: 11 (outside the grid's 0-2)")
    ap.add_argument("--envs", type=int, nargs="*", default=[], help="environments of extra batched learners")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores, as train() sets)")
    ap.add_argument("--mgcl", action="store_true", help="speed: the batched learners with MgCl (no stepwise one)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    a.frames = a.frames or (200_000 if a.learning else 20_000)
    a.seed = (11 if a.learning else 0) if a.seed is None else a.seed
    payload = learning(a) if a.learning else speed(a)
    script = Path(sys.argv[0]).resolve()
    script = script.relative_to(ROOT) if script.is_relative_to(ROOT) else script
    payload.update(command=" ".join(["python", str(script), *(argv if argv is not None else sys.argv[1:])]),
                   torch_threads=torch.get_num_threads(), learner_files_modified=_learner_files_modified(),
                   provenance=provenance())
    out = Path(a.out or ROOT / "benchmarks" / "results" / ("gen-learner-learning.json" if a.learning
                                                           else "gen-learner.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(payload, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
