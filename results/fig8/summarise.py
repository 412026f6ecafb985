"""One row per stored run of this grid: did it learn its training rooms, and what did it do in unseen ones.

    python results/fig8/summarise.py [ROOMS ...]      # every number of rooms when none is given

Columns, all read from each result file (``mgvn.experiments`` writes them):
``score / oracle``: its training-room score (episodes per 2000 frames, ``final_eval``, sampling policy) over the
shortest-path policy's in the same rooms; ``training`` and ``held-out``: success of the sampling policy under the
test protocol (150 actions, the same episodes for the controls) in its own rooms and in the unseen ones;
``best control``: the held-out success of the best of the random walk, the same policy shown another target, and
the walk with the policy's action frequencies (its name in brackets); ``excess``: held-out minus best control, in
points. A footer gives each cell's runs, seeds and training seconds.
"""
import sys
from collections import defaultdict
from pathlib import Path

from mgvn.experiments import FIG8_LABELS, load_results

HERE = Path(__file__).resolve().parent
SHORT = {"random": "random", "shuffled_targets": "shuffled", "action_frequency_walk": "freq walk"}


def model(r):
    return FIG8_LABELS[r["config"]["method"]] + (", MgCl" if r["config"].get("mgcl") else "")


def main(rooms):
    runs = [r for r in load_results(HERE) if (r.get("held_out_eval") or {}).get("controls")]
    runs = [r for r in runs if not rooms or int(r["config"]["rooms"]) in rooms]
    runs.sort(key=lambda r: (r["config"]["rooms"], not r["config"].get("mgcl"), r["config"]["method"], r["seed"]))
    print("| rooms | model | seed | frames | train s | score / oracle | training | held-out | best control | excess |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    cells = defaultdict(lambda: [0, set(), 0.0])
    for r in runs:
        fe, c = r["final_eval"], r["held_out_eval"]["controls"]
        ho = c["held_out"]
        best = ho["best_control"]
        frac = fe["sampling"]["episodes_per_2000_frames"] / fe["oracle"]["episodes_per_2000_frames"]
        print(f"| {r['config']['rooms']} | {model(r)} | {r['seed']} | {r['frames']:,} | {r['train_wall_time_s']:,.0f} | "
              f"{frac:.2f} | {c['training']['policy']:.3f} | {ho['policy']:.3f} | {ho[best]:.3f} ({SHORT[best]}) | "
              f"{(ho['policy'] - ho[best]) * 100:+.1f} |")
        cell = cells[(r["config"]["rooms"], model(r))]
        cell[0] += 1
        cell[1].add(r["seed"])
        cell[2] += r["train_wall_time_s"]
    print()
    for (k, m), (n, seeds, wall) in sorted(cells.items()):
        print(f"- {k} rooms, {m}: {n} run{'s' if n > 1 else ''} (seed{'s' if n > 1 else ''} {', '.join(map(str, sorted(seeds)))}), "
              f"{wall:,.0f} s of training")
    print(f"\n{len(runs)} runs, {sum(c[2] for c in cells.values()):,.0f} s of training in all")


if __name__ == "__main__":
    main({int(a) for a in sys.argv[1:]})
