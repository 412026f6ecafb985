"""Fig. 8 pilot: held-out success over training, and frames per second (seed 10, not a grid seed).

    python results/pilot-fig8/pilot.py METHOD ROOMS FRAMES OUT.json [EVERY]

trains ``GeneralisationConfig(method=METHOD, rooms=ROOMS, envs=16, seed=10, total_frames=FRAMES)``
and every EVERY frames (default 250,000) measures ``held_out_success`` (20 episodes per target)."""
import json, sys, time, dataclasses
import numpy as np
from mgvn.generalisation.train import GeneralisationConfig, train, held_out_success
from mgvn.runs import provenance
method, rooms, frames = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
out = sys.argv[4]
every = int(sys.argv[5]) if len(sys.argv) > 5 else 250_000
cfg = GeneralisationConfig(method=method, rooms=rooms, envs=16, seed=10, total_frames=frames, checkpoint_every=0)
marks, t0, last = [], time.time(), [0]
train_time = [0.0]
def cb(f, s, net):
    if f - last[0] >= every:
        last[0] = f
        t = time.time()
        ev = held_out_success(net, episodes_per_goal=20)
        net.train()
        marks.append({"frames": f, "elapsed_s": round(t - t0, 1), "held_out_sampling": ev["sampling"]["success_rate"],
                      "held_out_greedy": ev["greedy"]["success_rate"], "random": ev["random"]["success_rate"],
                      "stats": {k: round(v, 3) for k, v in s.items() if isinstance(v, float)}})
        print(json.dumps(marks[-1]), flush=True)
res = train(cfg, progress=False, callback=cb)
json.dump({"config": dataclasses.asdict(cfg), "marks": marks, "curve": res.curve.tolist(), "wall_s": time.time() - t0,
           "train_wall_s": res.wall_time, "provenance": provenance()}, open(out, "w"), indent=1)
print("done", res.frames, round(time.time() - t0), flush=True)
