"""Fig. 8 learning pilot: one factor of ``GeneralisationConfig`` changed at a time, 4 training rooms.

    python results/pilot-fig8-learning/pilot.py NAME METHOD FRAMES [FIELD=VALUE ...]

trains ``GeneralisationConfig(method=METHOD, rooms=4, envs=16, seed=SEED, total_frames=FRAMES,
FIELD=VALUE...)`` (``rooms=8`` or ``envs=64`` among the FIELD=VALUE replace those two) through
the project's runner (:func:`mgvn.runner.run_one`: the result JSON with its training curve,
``final_eval`` in the training rooms with oracle and random, ``held_out_eval``
and provenance) into ``results/pilot-fig8-learning/NAME/``, then loads the trained network from
its final checkpoint and adds ``controls`` (:func:`mgvn.generalisation.controls.evaluate_controls`:
the test protocol in the training and the held-out rooms, with the random walk, shuffled targets
and the action-frequency walk; and the policy's entropy on those episodes) to the same JSON.
SEED defaults to 20 (``SEED=21`` in the environment changes it); seeds 0-4 are the grids'.
``final_eval`` in the training rooms runs ``EVAL_FRAMES`` frames (default 4,000, the grid's 20,000
cost more than a short run's training); its oracle and random rates are the stored grid's too.
"""
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import torch

from mgvn.generalisation.controls import evaluate_controls
from mgvn.generalisation.train import GeneralisationConfig, network
from mgvn.runner import final_checkpoint_path, run_one
from mgvn.runs import load_checkpoint, provenance

HERE = Path(__file__).resolve().parent


def parse(kv: str):
    k, _, v = kv.partition("=")
    field = {f.name: f for f in dataclasses.fields(GeneralisationConfig)}.get(k)
    if field is None:
        sys.exit(f"GeneralisationConfig has no field {k!r}")
    t = type(getattr(GeneralisationConfig(), k))
    return k, (v.lower() in ("1", "true", "yes")) if t is bool else t(v)


def main():
    name, method, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
    overrides = dict(parse(kv) for kv in sys.argv[4:])
    seed = int(os.environ.get("SEED", 20))
    if seed < 5:
        sys.exit("seeds 0-4 are the grids': use 20 or higher")
    settings = {"rooms": 4, "envs": 16, **overrides}  # FIELD=VALUE may change the rooms and environments too
    cfg = GeneralisationConfig(method=method, seed=seed, total_frames=frames, **settings).validate()
    out = HERE / name
    t0 = time.time()
    eval_frames = int(os.environ.get("EVAL_FRAMES", 4000))
    path = run_one(cfg, out, eval_frames=eval_frames)
    payload = json.loads(path.read_text())
    if "controls" not in payload and "controls" in (payload.get("held_out_eval") or {}):
        # the runner's held-out evaluation stores the controls already (mgvn.generalisation.train.held_out_eval)
        payload["controls"] = payload["held_out_eval"]["controls"]
        payload["pilot"] = {"name": name, "overrides": overrides, "command": " ".join(sys.argv)}
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(payload, indent=1))
        os.replace(tmp, path)
    if "controls" not in payload:
        d = load_checkpoint(final_checkpoint_path(out, cfg))
        net = network(cfg)
        net.load_state_dict(d["model"])
        torch.set_num_threads(os.cpu_count() or 1)
        t1 = time.time()
        payload["controls"] = evaluate_controls(net, cfg.scenes, num_goals=cfg.num_goals, goal_seed=cfg.goal_seed,
                                                episodes_per_goal=cfg.test_episodes_per_goal)
        payload["controls"]["wall_time_s"] = time.time() - t1
        payload["controls"]["provenance"] = provenance()
        payload["pilot"] = {"name": name, "overrides": overrides, "command": " ".join(sys.argv)}
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(payload, indent=1))
        os.replace(tmp, path)
    c = payload["controls"]
    print(json.dumps({"run": name, "wall_s": round(time.time() - t0, 1), "train_wall_s": round(payload["train_wall_time_s"], 1),
                      "train": {k: c["training"][k] for k in ("policy", "random", "shuffled_targets",
                                                               "action_frequency_walk", "policy_entropy_of_ln3")},
                      "held_out": {k: c["held_out"][k] for k in ("policy", "random", "shuffled_targets",
                                                                  "action_frequency_walk", "policy_entropy_of_ln3")}}))


if __name__ == "__main__":
    main()
