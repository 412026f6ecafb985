"""mgvn.claims: the intervals, the verdict rule on constructed seeds, judge() on stored-like results."""

import json
import math

import numpy as np
import pytest
from scipy import stats

from mgvn import claims
from mgvn.claims import MARGIN, Cell, Group, judge, judge_cell, judge_claim


def g(label, values, learned=True, wall=100.0):
    return Group(("t", label), label, np.asarray(values, dtype=float), learned, tuple(range(len(values))), wall)


def pair(claim, a, b, kind="better", cell="cell"):
    return Cell(claim, cell, "mean", kind, [(1.0, a), (-1.0, b)])


# ------------------------------------------------------------------ intervals against hand-computed values

def test_a_cells_interval_is_welchs_t_interval():
    a, b = g("a", [0.5, 0.6, 0.7]), g("b", [0.1, 0.2, 0.6])
    rec = judge_cell(pair("C1", a, b))
    # by hand: d = 0.6 - 0.3 = 0.3; s_a^2 = 0.01, s_b^2 = 0.07 (ddof=1); se^2 = (0.01 + 0.07) / 3
    se2 = (0.01 + 0.07) / 3
    df = se2 ** 2 / ((0.01 / 3) ** 2 / 2 + (0.07 / 3) ** 2 / 2)
    half = stats.t.ppf(0.975, df) * math.sqrt(se2)
    assert rec["estimate"] == pytest.approx(0.3)
    assert (rec["low"], rec["high"]) == (pytest.approx(0.3 - half), pytest.approx(0.3 + half))
    assert rec["seeds"] == 3 and rec["kind"] == "better"


def test_probability_of_improvement_counts_pairs_and_half_ties():
    a, b = g("a", [1.0, 2.0, 3.0]), g("b", [2.0, 0.0])
    # pairs (x > y): 1>2 no, 1>0 yes, 2=2 half, 2>0 yes, 3>2 yes, 3>0 yes: 4.5 of 6
    assert judge_cell(pair("C1", a, b))["poi"] == pytest.approx(4.5 / 6)


def test_t_interval_covers_the_true_difference_95_percent_of_the_time_with_3_seeds():
    rng = np.random.default_rng(1)
    hits, trials = 0, 2000
    for _ in range(trials):
        a, b = g("a", rng.normal(0.5, 0.1, 3)), g("b", rng.normal(0.4, 0.05, 3))
        r = judge_cell(pair("C1", a, b))
        hits += r["low"] <= 0.1 <= r["high"]
    assert 0.93 <= hits / trials <= 0.985  # Welch's interval is slightly conservative at 3 seeds


def test_the_uncorrected_percentile_bootstrap_of_3_seeds_is_too_narrow_and_the_rescaled_one_over_cells_is_not():
    rng = np.random.default_rng(2)
    trials = 300

    def coverage(cells_per_claim, rescale):
        hits = 0
        for t in range(trials):
            cells = [pair("C1", g(f"a{i}", rng.normal(0.6, 0.1, 3)), g(f"b{i}", rng.normal(0.5, 0.1, 3)))
                     for i in range(cells_per_claim)]
            if rescale:
                b = claims.bootstrap_mean(cells, reps=1000, seed=t)
                lo, hi = b["low"], b["high"]
            else:  # the plain percentile bootstrap of one cell
                x = np.asarray(cells[0].terms[0][1].values)
                y = np.asarray(cells[0].terms[1][1].values)
                r = np.random.default_rng(t)
                d = x[r.integers(0, 3, (1000, 3))].mean(1) - y[r.integers(0, 3, (1000, 3))].mean(1)
                lo, hi = np.percentile(d, [2.5, 97.5])
            hits += lo <= 0.1 <= hi
        return hits / trials

    assert coverage(1, rescale=False) < 0.88  # why a single cell gets a t-interval instead
    assert 0.92 <= coverage(8, rescale=True) <= 0.98  # eight cells of 3 seeds, stratified and rescaled
    assert 0.92 <= coverage(2, rescale=True) <= 0.98  # and two, widened by t(df) / z


# ------------------------------------------------------------------ the verdict rule, one case of each

def test_one_case_of_each_verdict():
    up = judge_cell(pair("C1", g("a", [0.60, 0.62, 0.64]), g("b", [0.40, 0.41, 0.42])))
    assert up["verdict"] == "reproduced" and up["clears_margin"]
    small = judge_cell(pair("C1", g("a", [0.420, 0.421, 0.422]), g("b", [0.400, 0.401, 0.402])))
    assert small["verdict"] == "reproduced" and small["clears_margin"] is False  # 2% of the oracle: below the margin
    assert claims.verdict_label(small) == "reproduced (below the margin)"
    down = judge_cell(pair("C1", g("a", [0.30, 0.31, 0.32]), g("b", [0.50, 0.52, 0.51])))
    assert down["verdict"] == "contradicted"
    tie = judge_cell(pair("C1", g("a", [0.50, 0.51, 0.49]), g("b", [0.50, 0.495, 0.505])))
    assert tie["verdict"] == "equivalent"
    noisy = judge_cell(pair("C1", g("a", [0.2, 0.6, 0.5]), g("b", [0.3, 0.5, 0.2])))
    assert noisy["verdict"] == "inconclusive" and (noisy["seeds_to_resolve"] is None or noisy["seeds_to_resolve"] > 3)
    flat = judge_cell(pair("C1", g("a", [0.60, 0.62, 0.64], learned=False), g("b", [0.40, 0.41, 0.42], learned=False)))
    assert flat["verdict"] == "untestable" and "did not learn" in flat["note"]


def test_seeds_to_resolve_is_where_the_t_interval_at_the_observed_spread_decides():
    a, b = g("a", [0.55, 0.65, 0.75], wall=200.0), g("b", [0.45, 0.55, 0.65], wall=100.0)  # d = 0.1, s = 0.1 each
    rec = judge_cell(pair("C1", a, b))
    n = rec["seeds_to_resolve"]
    assert rec["verdict"] == "inconclusive" and n is not None

    def half(k):
        se = math.sqrt(2 * 0.01 / k)
        return stats.t.ppf(0.975, 2 * k - 2) * se  # equal variances: Welch's df is 2k - 2

    assert half(n) < 0.1 <= half(n - 1)
    assert rec["extra_runs"] == 2 * (n - 3)
    assert rec["extra_hours"] == pytest.approx((n - 3) * 300.0 / 3600)


def test_near_and_not_worse_claims_read_the_margin_both_ways():
    near = judge_cell(Cell("C8a", "c", "success", "near", [(1.0, g("m", [0.14, 0.15, 0.13])),
                                                           (-1.0, g("r", [0.13, 0.13, 0.13]))]))
    assert near["verdict"] == "reproduced"
    far = judge_cell(Cell("C8a", "c", "success", "near", [(1.0, g("m", [0.40, 0.41, 0.42])),
                                                          (-1.0, g("r", [0.13, 0.13, 0.13]))]))
    assert far["verdict"] == "contradicted"
    holds = judge_cell(Cell("C6c", "c", "mean", "not_worse", [(1.0, g("k", [0.50, 0.51, 0.52])),
                                                              (-1.0, g("one", [0.52, 0.53, 0.51]))]))
    assert holds["verdict"] == "reproduced"
    drops = judge_cell(Cell("C6c", "c", "mean", "not_worse", [(1.0, g("k", [0.30, 0.31, 0.32])),
                                                              (-1.0, g("one", [0.52, 0.53, 0.51]))]))
    assert drops["verdict"] == "contradicted"


def test_a_cell_with_one_seed_is_inconclusive_with_no_interval():
    rec = judge_cell(pair("C1", g("a", [0.9]), g("b", [0.1, 0.2, 0.3])))
    assert rec["verdict"] == "inconclusive" and math.isnan(rec["low"]) and rec["note"] == "one seed: no interval"
    assert rec["seeds"] == 1 and rec["seeds_to_resolve"] is None


def test_a_claim_over_mixed_cells_sets_untestable_cells_aside_and_judges_the_mean():
    cells = [pair("C1", g(f"a{i}", [0.60, 0.62, 0.64]), g(f"b{i}", [0.40, 0.41, 0.42]), cell=f"up {i}") for i in range(2)]
    cells.append(pair("C1", g("a9", [0.2, 0.6, 0.5]), g("b9", [0.3, 0.5, 0.2]), cell="noisy"))
    cells.append(pair("C1", g("af", [0.01, 0.0, 0.0], learned=False), g("bf", [0.0, 0.0, 0.01], learned=False),
                      cell="flat"))
    *rows, head = judge_claim("C1", cells)
    assert [r["verdict"] for r in rows] == ["reproduced", "reproduced", "inconclusive", "untestable"]
    assert head["level"] == "claim" and head["cell"] == "all" and head["testable_cells"] == 3
    assert head["cells"] == {"reproduced": 2, "contradicted": 0, "equivalent": 0, "inconclusive": 1, "untestable": 1}
    assert head["estimate"] == pytest.approx(np.mean([r["estimate"] for r in rows[:3]]))
    assert head["verdict"] == "reproduced" and not head["every_cell"]
    assert head["low"] > 0 and head["poi"] is not None and head["poi_low"] <= head["poi"] <= head["poi_high"]
    # one contradicted cell contradicts a claim about every cell
    down = pair("C1", g("ad", [0.30, 0.31, 0.32]), g("bd", [0.50, 0.52, 0.51]), cell="down")
    *_, head = judge_claim("C1", cells + [down])
    assert head["verdict"] == "contradicted" and "down" in head["note"]
    # nothing learned anywhere: the claim is untestable, never a failure
    *_, head = judge_claim("C1", cells[3:])
    assert head["verdict"] == "untestable"
    assert judge_claim("C1", [])[0]["verdict"] == "untestable"


def test_the_bootstrap_is_reproducible():
    cells = [pair("C1", g(f"a{i}", [0.5, 0.6, 0.7]), g(f"b{i}", [0.4, 0.5, 0.5])) for i in range(3)]
    assert claims.bootstrap_mean(cells) == claims.bootstrap_mean(cells)


# ------------------------------------------------------------------ judge() on result files

def _fig6(scene, k, method, seed, level, oracle=200.0, random=3.0):
    curve = [float(level)] * 10
    return {"name": f"{scene}-s0_{k}goals_{method}_seed{seed}",
            "config": {"scene": scene, "num_goals": k, "method": method, "seed": seed}, "seed": seed,
            "curve": curve, "curve_frames": [2000 * (i + 1) for i in range(10)], "frames": 20_000, "wall_time_s": 60.0,
            "final_eval": {"oracle": {"episodes_per_2000_frames": oracle},
                           "random": {"episodes_per_2000_frames": random}}}


def _write(folder, results):
    folder.mkdir(parents=True, exist_ok=True)
    for r in results:
        (folder / f"{r['name']}.json").write_text(json.dumps(r))


def _by(records, claim, cell="all"):
    return next(r for r in records if r["claim"] == claim and r["cell"] == cell)


def test_judge_reads_the_stored_grids_and_gates_on_learning(tmp_path):
    rs = []
    for seed, jitter in enumerate((0.0, 2.0, -2.0)):
        for k, a3c in ((2, 100), (4, 4)):  # A3C learns with 2 goals, stays at random (3) with 4
            rs += [_fig6("Bathroom", k, "a3c", seed, a3c + jitter), _fig6("Bathroom", k, "invdm", seed, 150 + jitter),
                   _fig6("Bathroom", k, "mgcl", seed, a3c + 0.5 * jitter),
                   _fig6("Bathroom", k, "invdm+mgcl", seed, 152 - jitter)]
    _write(tmp_path / "fig6", rs)
    rec = judge(tmp_path)
    assert [r["claim"] for r in rec if r["level"] == "claim"] == list(claims.TEXTS)
    assert _by(rec, "C1", "Bathroom 2 goals")["verdict"] == "reproduced"
    assert _by(rec, "C1")["verdict"] == "reproduced" and _by(rec, "C1")["every_cell"]
    assert _by(rec, "C4", "Bathroom 2 goals")["verdict"] == "equivalent"  # MgCl = A3C, a tie shown
    # 4 goals: MgCl and A3C both at the random walk: that cell cannot judge C4
    assert _by(rec, "C4", "Bathroom 4 goals")["verdict"] == "untestable"
    assert _by(rec, "C3", "Bathroom")["verdict"] == "reproduced"  # A3C drops 0.48 of the oracle, InvDM none
    assert _by(rec, "C2")["verdict"] == "untestable" and "no stored runs" in _by(rec, "C2")["note"]
    assert _by(rec, "C8a")["verdict"] == "untestable"
    # a grid where A3C never learns, even with 2 goals: C3 has nothing to drop from
    flat = [r for r in rs if r["config"]["method"] != "a3c"] + [_fig6("Bathroom", k, "a3c", s, 4) for k in (2, 4)
                                                                for s in range(3)]
    _write(tmp_path / "flat" / "fig6", flat)
    assert _by(judge(tmp_path / "flat"), "C3", "Bathroom")["verdict"] == "untestable"


def _fig8(rooms, method, seed, held_out, train_fraction, random=0.13):
    return {"name": f"rooms{rooms}_5goals_{method}_seed{seed}", "config": {"rooms": rooms, "method": method, "seed": seed},
            "seed": seed, "wall_time_s": 300.0,
            "final_eval": {"sampling": {"episodes_per_2000_frames": 100.0 * train_fraction},
                           "random": {"episodes_per_2000_frames": 1.0},
                           "oracle": {"episodes_per_2000_frames": 100.0}},
            "held_out_eval": {"sampling": {"success_rate": held_out}, "random": {"success_rate": random},
                              "oracle": {"success_rate": 1.0}}}


def test_c8_is_untestable_where_the_models_did_not_learn_their_training_rooms(tmp_path):
    rs = []
    for seed, j in enumerate((0.0, 0.01, -0.01)):
        # 4 rooms: every model learned its training rooms; 8 rooms: none did (near-uniform policies)
        rs += [_fig8(4, "gen-a3c", seed, 0.14 + j, 0.5), _fig8(4, "gen-a3c+loop", seed, 0.30 + j, 0.6),
               _fig8(8, "gen-a3c", seed, 0.13 + j, 0.02), _fig8(8, "gen-a3c+loop", seed, 0.20 + j, 0.05)]
    _write(tmp_path / "fig8", rs)
    rec = judge(tmp_path)
    assert _by(rec, "C8a", "4 rooms, A3C")["verdict"] == "reproduced"  # 14% against the walk's 13%
    assert _by(rec, "C8a", "8 rooms, A3C")["verdict"] == "untestable"
    assert _by(rec, "C8b", "4 rooms")["verdict"] == "reproduced"
    assert _by(rec, "C8b", "8 rooms")["verdict"] == "untestable"
    assert _by(rec, "C8b")["verdict"] == "reproduced" and _by(rec, "C8b")["testable_cells"] == 1
    assert _by(rec, "C8c")["verdict"] == "untestable"  # no A3C+Mapper runs


def test_a_near_claim_counts_a_gap_of_exactly_the_margin_as_near():
    assert 0.20 - 0.15 > 0.05  # floating point overshoots the margin here
    assert claims._judge_interval("near", 0.20 - 0.15, 0.20 - 0.15) == "reproduced"
    assert claims._judge_interval("better", -MARGIN, 0.30 - 0.25) == "equivalent"


def test_a_damaged_result_file_is_named_with_what_to_do(tmp_path, capsys):
    from mgvn.__main__ import main
    from mgvn.experiments import load_results

    r = _fig6("Bathroom", 2, "a3c", 0, 50)
    _write(tmp_path / "fig6", [r])
    path = tmp_path / "fig6" / f"{r['name']}.json"
    path.write_text(path.read_text()[:120])  # cut short, as a full disk leaves it
    with pytest.raises(claims.ResultFileError, match=f"{path}: not a complete result file.*Move it aside"):
        load_results(tmp_path / "fig6")
    with pytest.raises(claims.ResultFileError, match=str(path)):
        judge(tmp_path)
    assert main(["claims", "--results", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mgvn: error: {path}: not a complete result file")
    # the grid runner names it too, before any run trains
    assert main(["fig6", "--out", str(tmp_path / "fig6"), "--scenes", "Bathroom", "--goals", "2", "--methods", "a3c",
                 "--seeds", "1", "--frames", "1000", "--workers", "1", "--envs-per-worker", "2"]) == 2
    assert f"mgvn: error: {path}: not a complete result file" in capsys.readouterr().err


def test_the_claims_command_prints_every_claim(capsys):
    from mgvn.__main__ import main

    assert main(["claims"]) == 0
    out = capsys.readouterr().out
    for cid in claims.TEXTS:
        assert f"| {cid} | **" in out
    assert main(["claims", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["verdict"] for r in rows} <= set(claims.VERDICTS)
    assert main(["claims", "--results", "/no/such/folder"]) == 2


def test_tables_and_the_interval_figure_show_every_record():
    import matplotlib

    matplotlib.use("Agg")
    from mgvn.experiments import seeds_table
    from mgvn.viz import claim_intervals

    rs = [_fig6("Bathroom", 2, m, s, lvl + s) for m, lvl in (("a3c", 40), ("invdm", 90)) for s in range(3)]
    rs.append(_fig6("Bathroom", 2, "invdm", 3, 91))
    table = seeds_table(rs)
    assert "| cell | a3c | invdm |" in table and "| Bathroom 2 goals | 0-2 | 0-3 |" in table
    rec = claims.judge_runs(fig6=rs)
    md = claims.format_table(rec, level="all", claims="C1")
    assert md.count("\n") == 3 and "| C1 | Bathroom 2 goals | **reproduced" in md and "| C1 | all | **reproduced" in md
    side = claims.compare_verdicts({"a": rec, "b": rec}, claims=["C1", "C4"])
    assert side.splitlines()[0] == "| claim | a | b |" and side.count("| C1 |") == 1 and "| C4 |" in side
    fig = claim_intervals(claims.select(rec, "C1", level="all"))
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["C1 Bathroom 2 goals", "C1"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["reproduced"]


def test_fig8_training_scores_are_fractions_of_the_oracle_in_the_training_rooms():
    from mgvn.experiments import fig8_training_scores

    rs = [_fig8(4, "gen-a3c", s, 0.14, frac) for s, frac in enumerate((0.2, 0.4))]
    scores = fig8_training_scores(rs)
    assert scores[(4, "gen-a3c")] == (pytest.approx(0.3), pytest.approx(np.std([0.2, 0.4], ddof=1)), 2)
    assert scores[(4, "random")][0] == pytest.approx(0.01)


def test_with_stored_controls_c8_counts_only_success_above_them(tmp_path):
    def with_controls(r, best_control):
        pol = r["held_out_eval"]["sampling"]["success_rate"]
        r["held_out_eval"]["controls"] = {"held_out": {"policy": pol, "random": 0.13, "shuffled_targets": 0.1,
                                                       "action_frequency_walk": best_control,
                                                       "best_control": "action_frequency_walk",
                                                       "excess": pol - best_control}}
        return r

    rs = []
    for seed, j in enumerate((0.0, 0.01, -0.01)):
        # Loop succeeds 10 points more than A3C, but its own goal-blind walk does as well: no goal understanding
        rs += [with_controls(_fig8(4, "gen-a3c", seed, 0.20 + j, 0.5), 0.19),
               with_controls(_fig8(4, "gen-a3c+loop", seed, 0.30 + j, 0.6), 0.29 + 2 * j)]
    _write(tmp_path / "fig8", rs)
    rec = judge(tmp_path)
    loop = _by(rec, "C8b", "4 rooms")
    assert loop["estimate"] == pytest.approx(0.0, abs=1e-9) and loop["verdict"] != "reproduced"
    assert "above its controls" in loop["methods"][0]
    c8a = _by(rec, "C8a", "4 rooms, A3C")  # 20% against its best control's 19%
    assert c8a["estimate"] == pytest.approx(0.01) and c8a["methods"][1].startswith("best control")


def test_runs_that_relabel_are_compared_only_with_runs_that_relabel(tmp_path):
    def mgcl(r):
        r["config"]["mgcl"] = True
        r["name"] = r["name"].replace("_seed", "_mgcl_seed")
        return r

    rs = []
    for seed, j in enumerate((0.0, 0.01, -0.01)):
        # plain: Loop 10 points above A3C; with MgCl: A3C+MgCl as good as Loop+MgCl
        rs += [_fig8(4, "gen-a3c", seed, 0.20 + j, 0.5), _fig8(4, "gen-a3c+loop", seed, 0.30 + j, 0.6),
               mgcl(_fig8(4, "gen-a3c", seed, 0.40 + j, 0.7)), mgcl(_fig8(4, "gen-a3c+loop", seed, 0.40 - j, 0.7))]
    _write(tmp_path / "fig8", rs)
    rec = judge(tmp_path)
    plain, relabelled = _by(rec, "C8b", "4 rooms"), _by(rec, "C8b", "4 rooms, MgCl")
    assert plain["estimate"] == pytest.approx(0.10) and plain["verdict"] == "reproduced"
    assert relabelled["estimate"] == pytest.approx(0.0, abs=1e-9) and relabelled["verdict"] == "equivalent"
    assert relabelled["methods"][0].startswith("A3C+Loop, MgCl (4 rooms")

    from mgvn.experiments import fig8_cells, fig8_training_scores

    cells = fig8_cells(rs)
    assert cells[(4, "gen-a3c")]["success"][0] == pytest.approx(0.20)
    assert cells[(4, "gen-a3c+mgcl")]["success"][0] == pytest.approx(0.40)
    assert fig8_training_scores(rs)[(4, "gen-a3c+mgcl")][0] == pytest.approx(0.7)


def test_the_transfer_figure_draws_a_point_and_a_control_per_run_with_controls():
    import matplotlib

    matplotlib.use("Agg")
    from mgvn.viz import fig8_transfer

    def controls(policy_train, policy_held, best):
        return {"training": {"policy": policy_train, "random": 0.2},
                "held_out": {"policy": policy_held, "random": 0.13, "shuffled_targets": best,
                             "action_frequency_walk": 0.1, "best_control": "shuffled_targets",
                             "excess": policy_held - best}}

    rs = [_fig8(4, "gen-a3c", 0, 0.2, 0.5), _fig8(8, "gen-a3c+loop", 0, 0.3, 0.6), _fig8(8, "gen-a3c", 1, 0.2, 0.5)]
    rs[0]["held_out_eval"]["controls"] = controls(0.6, 0.25, 0.15)
    rs[1]["held_out_eval"]["controls"] = controls(0.7, 0.35, 0.30)  # rs[2] has none: left out
    fig = fig8_transfer(rs, labels={"gen-a3c": "A3C", "gen-a3c+loop": "A3C+Loop"})
    ax = fig.axes[0]
    points = sorted((tuple(line.get_xdata()), tuple(line.get_ydata())) for line in ax.lines
                    if line.get_marker() in ("o", "s"))
    assert points == [((60.0,), (25.0,)), ((70.0,), (35.0,))]
    strokes = sorted(tuple(line.get_ydata()) for line in ax.lines if len(line.get_xdata()) == 2
                     and line.get_xdata()[0] == line.get_xdata()[1] and line.get_linestyle() == "-")
    assert strokes == [(15.0, 25.0), (30.0, 35.0)]  # each point joined to its best control
    assert [t.get_text() for t in ax.get_legend().get_texts()][:2] == ["A3C", "A3C+Loop"]
