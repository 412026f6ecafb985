"""The pilot table: training-room score per 50,000 frames, entropy, and the controls of each run.

    python results/pilot-fig8-learning/summarise.py [FRAMES [EVERY]] > results/pilot-fig8-learning/table.md

EVERY (default 1) prints every EVERY-th 50,000-frame block only (2: the blocks ending at 100k, 200k, ...).

Reads every ``*/rooms*_*.json`` here, and as the baseline the first FRAMES frames of the stored
Fig. 8 grid's 4-room runs of the same models (results/fig8-500k, seeds 0-2, default settings).
Scores are episodes per 2000 frames over the 20 targets (mgvn.experiments.complete_curve);
``last 10% / oracle``: the last 10% of the (first FRAMES frames of the) run over the shortest-path policy's score in the same rooms.
``take-off / plateau / F``: the frames rule (mgvn.generalisation.frames_rule) on the whole run: the 50,000-frame block
where the score first rose by 5% of the oracle; the frames at the end of the first block after which two blocks in a
row rose by less ("still rising": none yet); ``F``, the later of that and the first block at 0.4 of the oracle.
"""
import glob
import json
import sys
from pathlib import Path

import numpy as np

from mgvn.experiments import complete_curve
from mgvn.generalisation.frames_rule import BLOCK_FRAMES, plateau, training_frames

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
W = 25  # 2000-frame windows per 50,000 frames


def row(name, r, frames, every=1):
    c = complete_curve(r)[:frames // 2000]
    blocks = [c[i:i + W].mean() for i in range(0, len(c) - W + 1, W)][every - 1::every]
    oracle = r["final_eval"]["oracle"]["episodes_per_2000_frames"]
    n = max(1, round(len(c) * 0.1))
    ts = r.get("train_stats", {})
    cfg = r["config"]
    setting = f"{cfg['rooms']} rooms, {cfg['envs']} envs" + (", MgCl" if cfg.get("mgcl") else "") + \
        (f", lr {cfg['lr']:g}" if cfg["lr"] != 7e-4 else "")
    out = [name, cfg["method"], setting, str(r["seed"])] + [f"{b:.1f}" for b in blocks]
    out.append(f"{c[-n:].mean() / oracle:.3f}")
    p = plateau(complete_curve(r), oracle)
    k = BLOCK_FRAMES // 1000
    frames, why = training_frames(complete_curve(r), oracle)
    out.append(("-" if p.takeoff_block is None else f"{p.takeoff_block * k}-{(p.takeoff_block + 1) * k}k") + " / "
               + (f"{p.frames:,}" if p.frames else p.status) + " / " + (f"**{frames:,}** ({why})" if frames else why))
    ctl = r.get("controls")
    if ctl:
        t, h = ctl["training"], ctl["held_out"]
        out += [f"{t['policy_entropy_of_ln3']:.3f}",
                f"{t['policy']:.3f} / {t['random']:.3f} / {t['shuffled_targets']:.3f} / {t['action_frequency_walk']:.3f}",
                f"{h['policy']:.3f} / {h['random']:.3f} / {h['shuffled_targets']:.3f} / {h['action_frequency_walk']:.3f}"]
    else:
        out += ["", "", ""]
    out.append(f"{ts.get('grad_norm', float('nan')):.3f}" + (f" / {ts['aux_grad_norm']:.2f}" if "aux_grad_norm" in ts else ""))
    out.append(f"{r['train_wall_time_s']:.0f}")
    return out, len(blocks)


def main(frames=150_000, every=1):
    rows = []
    for f in sorted(glob.glob(str(HERE / "*" / "rooms*_*.json"))):
        r = json.loads(Path(f).read_text())
        rows.append(row(Path(f).parent.name, r, frames, every))
    for f in sorted(glob.glob(str(ROOT / "results/fig8-500k/rooms4_5goals_gen-a3c_seed*.json"))
                    + glob.glob(str(ROOT / "results/fig8-500k/rooms4_5goals_gen-a3c+loop+mapper_seed*.json"))):
        r = json.loads(Path(f).read_text())
        out, nb = row("grid (default, 500k run)", r, frames, every)
        rows.append((out, nb))
    nb = max(n for _, n in rows)
    head = ["run", "method", "setting", "seed"] + [f"{50 * (every * (i + 1) - 1)}-{50 * every * (i + 1)}k"
                                                   for i in range(nb)] + \
        ["last 10% / oracle", "take-off / plateau / F", "entropy / ln 3 (test eps.)",
         "training rooms: policy / random / shuffled / freq. walk", "held-out: policy / random / shuffled / freq. walk",
         "A3C grad norm / aux", "train s"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for out, n in rows:
        out = out[:4 + n] + [""] * (nb - n) + out[4 + n:]
        print("| " + " | ".join(out) + " |")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 150_000, int(sys.argv[2]) if len(sys.argv) > 2 else 1)
