"""The resumable grid runner, its result files, and the Fig. 6 scores on constructed results (the claims: test_claims.py)."""

import json

import numpy as np
import pytest

from mgvn.a3c import A3CConfig, load_checkpoint
from mgvn.experiments import (LocalExecutor, cell_scores, fig6_grid, final_checkpoint_path,
                              load_results, run_grid, run_name, stack_curves)


def _result(scene, k, method, seed, curve, oracle=200.0):
    return {"config": {"scene": scene, "num_goals": k, "method": method}, "seed": seed, "curve": curve,
            "curve_frames": [2000 * (i + 1) for i in range(len(curve))],
            "final_eval": {"oracle": {"episodes_per_2000_frames": oracle},
                           "random": {"episodes_per_2000_frames": 3.0}}}


def test_cell_scores_are_means_and_sample_stds_over_seeds():
    rs = [_result("Bathroom", 2, "a3c", seed, [level] * 10) for seed, level in enumerate((40, 40, 46))]
    cells = cell_scores(rs)
    mean, std, n = cells[("Bathroom", 2, "a3c")]["final"]
    assert (mean, n) == (42.0, 3) and std == pytest.approx(np.sqrt(12.0))  # ddof=1: (4 + 4 + 16) / 2
    assert cells[("Bathroom", 2, "a3c")]["oracle"] == 200.0


def test_grid_order_puts_seeds_outermost():
    cfgs = fig6_grid({"Bathroom": 100, "Kitchen": 100}, seeds=(0, 1), scenes=("Bathroom", "Kitchen"))
    assert len(cfgs) == 2 * 2 * 2 * 4
    assert {c.seed for c in cfgs[:16]} == {0}
    with pytest.raises(ValueError):
        fig6_grid({"Bathroom": 0}, scenes=("Bathroom",))


def test_fig6_command_passes_the_invdm_weight_to_every_run(monkeypatch, tmp_path):
    import mgvn.experiments as ex
    from mgvn.__main__ import main

    seen = []
    monkeypatch.setattr(ex, "run_grid", lambda cfgs, out, executor, **kwargs: seen.append((list(cfgs), out)) or [])
    argv = ["fig6", "--out", str(tmp_path), "--seeds", "2", "--scenes", "Bathroom", "--goals", "4",
            "--methods", "invdm", "invdm+mgcl", "--frames", '{"Bathroom": 1000}']
    assert main(argv + ["--invdm-coef", "1"]) == 0
    cfgs, out = seen[-1]
    assert out == str(tmp_path) and len(cfgs) == 2 * 2
    assert {(c.method, c.num_goals, c.total_frames, c.invdm_coef) for c in cfgs} == {
        ("invdm", 4, 1000, 1.0), ("invdm+mgcl", 4, 1000, 1.0)}
    assert main(argv) == 0  # without the option, A3CConfig's default weight
    assert {c.invdm_coef for c in seen[-1][0]} == {A3CConfig().invdm_coef}
    assert {c.seed for c in seen[-1][0]} == {0, 1} and {c.invdm_update for c in seen[-1][0]} == {"separate"}
    assert main(argv + ["--first-seed", "10", "--invdm-update", "joint"]) == 0  # a pilot's seeds, the summed loss
    assert {c.seed for c in seen[-1][0]} == {10, 11} and {c.invdm_update for c in seen[-1][0]} == {"joint"}


def test_runner_writes_results_with_provenance_and_skips_finished_runs(tmp_path):
    cfgs = [A3CConfig(scene="Bathroom", num_goals=2, method=m, total_frames=200, num_workers=1,
                      envs_per_worker=4, checkpoint_every=100) for m in ("a3c", "mgcl")]
    paths = run_grid(cfgs, tmp_path, LocalExecutor(1), eval_frames=400, eval_episodes_per_goal=2)
    r = json.loads((tmp_path / f"{run_name(cfgs[0])}.json").read_text())
    assert r["frames"] >= 200 and len(r["curve"]) == 1 and r["goals"]
    assert r["config"]["method"] == "a3c" and r["provenance"]["torch"] and "commit" in r["provenance"]
    assert r["train_wall_time_s"] > 0 and "greedy" in r["final_eval"]
    assert 0 <= r["feature_health"]["encoder_dead"] <= 1 and r["feature_health"]["policy_max_prob"] >= 1 / 3 - 1e-6
    assert not (tmp_path / "checkpoints" / f"{run_name(cfgs[0])}.pt").exists()  # nothing left to resume from
    final = final_checkpoint_path(tmp_path, cfgs[0])
    assert final.exists() and load_checkpoint(final)["frames"] == r["frames"]  # the trained network is kept
    before = [p.stat().st_mtime_ns for p in map(__import__("pathlib").Path, paths)]
    run_grid(cfgs, tmp_path, LocalExecutor(1), eval_frames=400, eval_episodes_per_goal=2)
    assert [p.stat().st_mtime_ns for p in map(__import__("pathlib").Path, paths)] == before
    assert len(load_results(tmp_path)) == 2


def test_frames_to_reach_dates_the_smoothed_crossing_by_its_last_window():
    from mgvn.experiments import frames_to_reach

    def run(curve, oracle=100.0, frames=None):
        return {"curve": curve, "curve_frames": [2000 * (i + 1) for i in range(len(curve))],
                "frames": 2000 * len(curve) if frames is None else frames,
                "final_eval": {"oracle": {"episodes_per_2000_frames": oracle}}}

    # smoothed over 5: 0, 8, 16, 24, 32 -> first >= 25 is the 5th, whose windows are 5..9: frame 18,000
    assert frames_to_reach(run([0, 0, 0, 0, 0, 40, 40, 40, 40, 40])) == 18_000
    assert frames_to_reach(run([0, 0, 0, 0, 0, 40, 40, 40, 40, 40]), fraction=0.5) is None
    assert frames_to_reach(run([0, 0, 0, 0, 0, 40, 40, 40, 40, 40]), window=1) == 12_000
    assert frames_to_reach(run([100, 0, 0, 0, 0, 0])) is None  # one spike, smoothed to 20
    # a last window holding 80 frames of the overshoot is not a window: never reached
    assert frames_to_reach(run([0] * 7 + [100], frames=14_080), fraction=0.1) is None
    with pytest.raises(ValueError):
        frames_to_reach(run([1, 2, 3]), fraction=0)


def test_stack_curves_cuts_to_the_shortest_and_smooths():
    class R:
        def __init__(self, n):
            self.curve = list(range(n))
            self.curve_frames = [2000 * (i + 1) for i in range(n)]

    frames, values = stack_curves([R(10), R(8)], window=3)
    assert values.shape == (2, 6) and values[0, 0] == 1.0 and frames[0] == 6000


def test_a_partly_filled_last_window_is_left_out_of_scores_and_curves():
    from mgvn.experiments import complete_curve, curves_by_method, run_scores

    r = {"curve": [10, 10, 10, 1], "frames": 6080, "curve_frames": [2000, 4000, 6000, 8000],
         "config": {"scene": "Bathroom", "num_goals": 2, "method": "a3c"},
         "final_eval": {"oracle": {"episodes_per_2000_frames": 50.0}, "random": {"episodes_per_2000_frames": 2.0}}}
    assert complete_curve(r).tolist() == [10, 10, 10]
    assert run_scores(r, tail=0.34)["final"] == 10.0 and run_scores(r)["mean"] == 10.0
    frames, c = curves_by_method([r], "Bathroom", 2, smooth=1)["a3c"]
    assert frames.tolist() == [2000, 4000, 6000] and c.tolist() == [[10, 10, 10]]
    assert complete_curve({"curve": [3, 4], "frames": 4000}).tolist() == [3, 4]


def test_a_rerun_is_judged_against_the_stored_runs_spread():
    from mgvn.experiments import rerun_within_spread

    stored = [_result("Bathroom", 2, "a3c", s, [v] * 10) for s, v in enumerate((40, 50, 60))]
    close = [_result("Bathroom", 2, "a3c", s, [v] * 10) for s, v in enumerate((45, 55, 58))]
    far = [_result("Bathroom", 2, "a3c", s, [v] * 10) for s, v in enumerate((70, 80, 75))]
    rows = rerun_within_spread(stored, close)
    assert [r["metric"] for r in rows] == ["mean", "final"] and all(r["within"] for r in rows)
    assert rows[0]["stored_std"] == pytest.approx(10.0)  # ddof=1: sqrt(((-10)^2 + 0 + 10^2) / 2)
    assert not any(r["within"] for r in rerun_within_spread(stored, far))
    assert rerun_within_spread(stored, [_result("Kitchen", 2, "a3c", 0, [1] * 10)]) == []  # no common cell


def test_a_pilot_picks_the_best_whole_run_mean_and_names_the_ties():
    from mgvn.experiments import pilot_scores

    rs = []
    for w, levels in ((0.1, (20, 30)), (1.0, (80, 100)), (10.0, (85, 86))):
        for seed, level in zip((10, 11), levels):
            r = _result("Bathroom", 4, "invdm+mgcl", seed, [level] * 10)
            r["config"].update(invdm_coef=w, seed=seed)
            rs.append(r)
    rows = pilot_scores(rs)
    assert [r["value"] for r in rows] == [0.1, 1.0, 10.0] and rows[0]["seeds"] == [10, 11]
    assert rows[1]["mean"] == (90.0, pytest.approx(14.142, rel=1e-3))  # std over seeds, ddof=1
    # 1.0 is best (90); 10.0 (85.5) is within the margin, 5% of the oracle 200; 0.1 (25) is not
    assert [r["best"] for r in rows] == [False, True, False]
    assert [r["tie"] for r in rows] == [False, False, True]


