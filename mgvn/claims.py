"""The paper's claims C1-C8 judged from stored results, with interval estimates over seeds.

Every claim compares methods in *cells* (a scene and goal count, a number of scenes, a
number of rooms; where a claim compares one method with several, a cell is one pair). The
score of a run is oracle-normalised: its curve's score (:func:`mgvn.experiments.run_scores`,
episodes per 2000 frames) over the shortest-path policy's on the same goals, or, for Fig. 8,
the held-out success rate (the oracle's is 1). A cell's *estimate* is a difference of mean
scores over seeds (``d = mean(A) - mean(B)``, or a difference of such differences for C2
and C3), judged against the practical margin :data:`MARGIN` (5% of the oracle; 5 points of
success for Fig. 8).

**Intervals.** Inside one cell there are usually 3 seeds a method. A percentile bootstrap
of 3 seeds has 10 distinct resamples and its variance is ``(n-1)/n`` of the sample's, so
it comes out too narrow; a cell's 95% interval is therefore Welch's t-interval of the
estimate (the groups' sample variances, ``ddof=1``, Welch-Satterthwaite degrees of
freedom). A claim that spans several cells is also judged on their mean, with a 95%
stratified bootstrap interval: every method's seeds in every cell are resampled on their
own (:data:`BOOTSTRAP_REPS` times), each resampled mean's deviation scaled by
``sqrt(n/(n-1))`` so that its variance is the unbiased one, the spread of the resampled
means widened by ``t(df)/z`` (Welch-Satterthwaite ``df`` of the mean's terms, as for one
cell), and the 2.5th-97.5th percentiles taken. ``tests/test_claims.py`` measures both intervals' coverage on seeds
drawn from a known distribution. Pairwise cells also give the probability of improvement,
``P(X > Y)`` for a seed ``X`` of the first method and ``Y`` of the second (ties count one
half), with its bootstrap interval (Agarwal et al., NeurIPS 2021).

Why not ``rliable``: it installs beside the pinned stack, but its stratified bootstrap
takes a runs x tasks matrix, one number of runs for every task, and our cells hold 3 to
5 seeds (extra seeds went to the cells where they decide most); its percentile intervals
also have the ``(n-1)/n`` narrowing above. The same stratified independent bootstrap is
written here in numpy, with the rescaling; ``scipy.stats`` gives the t quantiles.

**The verdict of a cell**, for a claim that ``d > 0`` (``kind="better"``):

- *untestable*: the compared methods did not learn the task they trained on (see
  :func:`learned`), so the cell cannot judge the claim;
- *reproduced*: the interval lies above zero (``clears_margin`` says whether the estimate
  also clears :data:`MARGIN`: a consistent gain of 2% of the oracle is not "much better");
- *contradicted*: it lies below zero;
- *equivalent*: it lies inside ``(-MARGIN, MARGIN)``: a tie shown;
- *inconclusive*: none of these; ``seeds_to_resolve`` is the number of seeds per method at
  which the observed spread would give an interval that decides (``None``: more than 64,
  or a single seed, whose spread is unknown).

For a claim that two scores are close (C8a, ``kind="near"``) reproduced means the interval
lies inside ``[-MARGIN, MARGIN]`` and contradicted that it lies wholly outside it; for a
claim that a score does not drop (C6c, ``kind="not_worse"``) reproduced means the interval
lies above ``-MARGIN`` and contradicted that it lies below it.

**The verdict of a claim**, from its cells' (every claim of the paper holds "in every"
cell it names):

1. untestable cells are set aside; if none is left, the claim is *untestable*;
2. if any testable cell is *contradicted*, so is the claim (with 95% intervals, a claim
   with many cells can be contradicted in one by chance about one time in 40 per cell);
3. otherwise the claim takes the verdict of its testable cells' mean estimate and its
   stratified bootstrap interval (one testable cell: that cell's t-interval), by the rule
   above; ``cells`` counts the cell verdicts, and ``every_cell`` says whether every testable
   cell is reproduced on its own.

:func:`judge` is the one entry point (``python -m mgvn claims`` prints it).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from .runs import ResultFileError, finite, read_result  # noqa: F401  (re-exported: the claims never read a damaged file)

MARGIN = 0.05  # the practical margin, as a fraction of the oracle (Fig. 6, 7) or of success (Fig. 8)
LEVEL = 0.95  # the intervals' confidence
BOOTSTRAP_REPS = 4000
BOOTSTRAP_SEED = 0  # the bootstrap's own generator: the same results give the same intervals
MAX_SEEDS = 64  # seeds_to_resolve looks this far
# Fig. 8: a model has learned its training rooms once its score there (episodes per 2000 frames,
# the policy of FIG8_POLICY) reaches this fraction of the oracle's. A near-uniform policy sits at
# about 0.01-0.09 of the oracle in those rooms; 0.3 is a policy that navigates them.
FIG8_LEARNED_FRACTION = 0.3
VERDICTS = ("reproduced", "contradicted", "equivalent", "inconclusive", "untestable")
KINDS = ("better", "near", "not_worse")

TEXTS = {
    "C1": "A3C+InvDM beats A3C in every scene and goal count (Fig. 6)",
    "C2": "the InvDM gain over A3C is larger in Kitchen than in Bathroom (Fig. 6)",
    "C3": "going from 2 to 4 goals, A3C drops more than A3C+InvDM (Fig. 6)",
    "C4": "A3C+MgCl beats A3C in every scene and goal count (Fig. 6)",
    "C5": "A3C+InvDM+MgCl beats A3C+InvDM and A3C+MgCl in every cell (Fig. 6)",
    "C6a": "multibranch beats single-branch in all four scenes, speed and reward (Fig. 7)",
    "C6b": "multibranch beats single-branch in all four scenes, reward reached (Fig. 7)",
    "C6c": "multibranch does not drop by more than the margin as scenes are added (Fig. 7)",
    "C7a": "InvDM+MgCl, multi- and single-branch, beats every baseline (Fig. 7)",
    "C7b": "the baselines rank TdVN > ICM > DQN+HER, DQN, A3C (Fig. 7)",
    "C8a": "A3C and A3C+InvDM stay near random in unseen rooms (Fig. 8)",
    "C8b": "A3C+Loop beats A3C in unseen rooms at every room count (Fig. 8)",
    "C8c": "A3C+Mapper beats A3C in unseen rooms at every room count (Fig. 8)",
    "C8d": "A3C+Loop+Mapper beats every other model in unseen rooms (Fig. 8)",
}


# ------------------------------------------------------------------ groups and cells

@dataclasses.dataclass
class Group:
    """One method's runs in one cell: their oracle-normalised scores, one per seed."""

    key: tuple
    label: str
    values: np.ndarray  # (n,) normalised scores
    learned: bool  # did these runs learn the task they trained on (mean over seeds)
    seeds: tuple = ()
    wall_s: float = float("nan")  # mean wall time of one run, seconds (the cost of another seed)

    @property
    def n(self) -> int:
        return len(self.values)


@dataclasses.dataclass
class Cell:
    """One comparison: ``estimate = sum(coef * mean(group))`` for ``terms``."""

    claim: str
    cell: str
    metric: str
    kind: str
    terms: list  # [(coef, Group)]
    needs: list | None = None  # groups that must have learned (None: any one of the terms' groups)

    @property
    def groups(self) -> list:
        return [g for _, g in self.terms]


def _t_quantile(df: float) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.5 + LEVEL / 2, df))


def _se_df(terms: Sequence, n_override: int | None = None) -> tuple[float, float]:
    """Welch's standard error and Welch-Satterthwaite degrees of freedom of ``sum(coef * mean)``."""
    parts, dfs = [], []
    for c, g in terms:
        n = g.n if n_override is None else n_override
        v = c * c * float(np.var(g.values, ddof=1)) / n
        parts.append(v)
        dfs.append(v * v / max(n - 1, 1))
    var = sum(parts)
    if var <= 0:
        return 0.0, float("inf")
    return math.sqrt(var), var * var / max(sum(dfs), 1e-300)


def _judge_interval(kind: str, low: float, high: float, margin: float = MARGIN) -> str:
    """The verdict of one interval of ``d`` (see the module docstring)."""
    eps = 1e-12  # a bound of exactly the margin counts as inside it, whatever the rounding
    if kind == "better":
        if low > 0:
            return "reproduced"
        if high < 0:
            return "contradicted"
        if -margin - eps <= low and high <= margin + eps:
            return "equivalent"
        return "inconclusive"
    if kind == "near":
        if -margin - eps <= low and high <= margin + eps:
            return "reproduced"
        if low > margin + eps or high < -margin - eps:
            return "contradicted"
        return "inconclusive"
    if kind == "not_worse":
        if low > -margin - eps:
            return "reproduced"
        if high < -margin - eps:
            return "contradicted"
        return "inconclusive"
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def _resolves(kind: str, d: float, half: float, margin: float = MARGIN) -> bool:
    return _judge_interval(kind, d - half, d + half, margin) != "inconclusive"


def seeds_to_resolve(terms: Sequence, kind: str, margin: float = MARGIN) -> int | None:
    """Seeds per method at which this cell's observed means and spreads would decide it (t-interval)."""
    if any(g.n < 2 for _, g in terms):
        return None
    d = sum(c * float(np.mean(g.values)) for c, g in terms)
    for n in range(2, MAX_SEEDS + 1):
        se, df = _se_df(terms, n)
        if _resolves(kind, d, _t_quantile(df) * se, margin):
            return n
    return None


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``P(X > Y)`` (ties one half) over the last axis; ``x``: (..., n), ``y``: (..., m)."""
    diff = x[..., :, None] - y[..., None, :]
    return ((diff > 0) + 0.5 * (diff == 0)).mean(axis=(-1, -2))


def _pairwise(cell: Cell) -> tuple | None:
    """``(A, B)`` for a cell ``mean(A) - mean(B)``; ``None`` for anything else."""
    if len(cell.terms) == 2 and sorted(c for c, _ in cell.terms) == [-1.0, 1.0]:
        a = next(g for c, g in cell.terms if c > 0)
        b = next(g for c, g in cell.terms if c < 0)
        return a, b
    return None


def _resample(groups: dict, reps: int, rng: np.random.Generator) -> dict:
    """``key -> (reps, n)`` resampled seeds of each group, independently (the stratified bootstrap),
    each resample's mean moved so that its deviation from the group's mean is scaled by ``sqrt(n/(n-1))``."""
    out = {}
    for key, g in groups.items():
        v = np.asarray(g.values, dtype=float)
        x = v[rng.integers(0, g.n, size=(reps, g.n))]
        if g.n > 1:
            mean = v.mean()
            shift = (x.mean(axis=1, keepdims=True) - mean) * (math.sqrt(g.n / (g.n - 1)) - 1)
            x = x + shift
        out[key] = x
    return out


def _mean_terms(cells: Sequence[Cell]) -> list:
    """The mean over ``cells`` of their estimates as one sum ``[(coef, Group)]``, a group shared by cells once."""
    coef: dict = {}
    groups: dict = {}
    for c in cells:
        for co, g in c.terms:
            coef[g.key] = coef.get(g.key, 0.0) + co / len(cells)
            groups[g.key] = g
    return [(co, groups[k]) for k, co in coef.items()]


def bootstrap_mean(cells: Sequence[Cell], reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED) -> dict:
    """The mean estimate over ``cells`` with its 95% stratified bootstrap interval, and the mean
    probability of improvement over the pairwise ones with its interval (``None`` if none is pairwise)."""
    groups = {g.key: g for c in cells for g in c.groups}
    x = _resample(groups, reps, np.random.default_rng(seed))
    est = np.mean([sum(co * float(np.mean(g.values)) for co, g in c.terms) for c in cells])
    reps_est = np.mean([sum(co * x[g.key].mean(axis=1) for co, g in c.terms) for c in cells], axis=0)
    # few seeds: widen the resampled spread by t(df) / z, df the Welch-Satterthwaite degrees of
    # freedom of the mean's terms (as the t-interval of one cell does; it tends to 1 with many seeds)
    _, df = _se_df([(co, g) for co, g in _mean_terms(cells) if g.n > 1])
    if math.isfinite(df):
        from scipy import stats

        reps_est = est + (reps_est - est) * _t_quantile(df) / float(stats.norm.ppf(0.5 + LEVEL / 2))
    lo, hi = np.percentile(reps_est, [50 * (1 - LEVEL), 50 * (1 + LEVEL)])
    out = {"estimate": float(est), "low": float(lo), "high": float(hi), "poi": None, "poi_low": None, "poi_high": None}
    pairs = [p for p in (_pairwise(c) for c in cells) if p is not None]
    if pairs:
        out["poi"] = float(np.mean([_poi(a.values, b.values) for a, b in pairs]))
        reps_poi = np.mean([_poi(x[a.key], x[b.key]) for a, b in pairs], axis=0)
        lo, hi = np.percentile(reps_poi, [50 * (1 - LEVEL), 50 * (1 + LEVEL)])
        out["poi_low"], out["poi_high"] = float(lo), float(hi)
    return out


def learned_ok(cell: Cell) -> bool:
    """Can the cell judge its claim: did the methods it needs learn their training task?"""
    if cell.needs is not None:
        return all(g.learned for g in cell.needs)
    return any(g.learned for g in cell.groups)


def judge_cell(cell: Cell, margin: float = MARGIN) -> dict:
    """One cell's record: estimate, t-interval, verdict, probability of improvement, seeds to resolve."""
    d = sum(c * float(np.mean(g.values)) for c, g in cell.terms)
    seeds = min(g.n for g in cell.groups)
    rec = {"claim": cell.claim, "text": TEXTS.get(cell.claim, ""), "cell": cell.cell, "level": "cell",
           "metric": cell.metric, "kind": cell.kind, "estimate": d, "low": float("nan"), "high": float("nan"),
           "margin": margin, "seeds": seeds, "methods": [g.label for g in cell.groups],
           "poi": None, "poi_low": None, "poi_high": None, "clears_margin": None, "seeds_to_resolve": None,
           "extra_runs": 0, "extra_hours": 0.0, "note": ""}
    if seeds >= 2:
        se, df = _se_df(cell.terms)
        half = _t_quantile(df) * se if se > 0 else 0.0
        rec["low"], rec["high"] = d - half, d + half
    pair = _pairwise(cell)
    if pair is not None:
        a, b = pair
        rec["poi"] = float(_poi(a.values, b.values))
        if seeds >= 2:
            x = _resample({a.key: a, b.key: b}, BOOTSTRAP_REPS, np.random.default_rng(BOOTSTRAP_SEED))
            lo, hi = np.percentile(_poi(x[a.key], x[b.key]), [50 * (1 - LEVEL), 50 * (1 + LEVEL)])
            rec["poi_low"], rec["poi_high"] = float(lo), float(hi)
    if not learned_ok(cell):
        rec["verdict"] = "untestable"
        who = cell.needs if cell.needs is not None else cell.groups
        rec["note"] = "did not learn its training task: " + ", ".join(g.label for g in who if not g.learned)
        return rec
    if seeds < 2:
        rec["verdict"] = "inconclusive"
        rec["note"] = "one seed: no interval"
        return rec
    rec["verdict"] = _judge_interval(cell.kind, rec["low"], rec["high"], margin)
    if cell.kind == "better":
        rec["clears_margin"] = bool(d > margin)
    if rec["verdict"] == "inconclusive":
        n = seeds_to_resolve(cell.terms, cell.kind, margin)
        rec["seeds_to_resolve"] = n
        if n is not None:
            extra = {g.key: (max(0, n - g.n), g.wall_s) for g in cell.groups}
            rec["extra_runs"] = sum(k for k, _ in extra.values())
            rec["extra_hours"] = float(sum(k * w for k, w in extra.values() if k) / 3600)
    return rec


def judge_claim(claim: str, cells: Sequence[Cell], margin: float = MARGIN) -> list[dict]:
    """The records of one claim: one per cell, then the claim's own (``cell == "all"``), by the module's rule."""
    rows = [judge_cell(c, margin) for c in cells]
    counts = {v: sum(r["verdict"] == v for r in rows) for v in VERDICTS}
    testable = [(c, r) for c, r in zip(cells, rows) if r["verdict"] != "untestable"]
    head = {"claim": claim, "text": TEXTS.get(claim, ""), "cell": "all", "level": "claim",
            "metric": cells[0].metric if cells else "", "kind": cells[0].kind if cells else "",
            "estimate": float("nan"), "low": float("nan"), "high": float("nan"), "margin": margin,
            "seeds": min((r["seeds"] for r in rows), default=0), "methods": [],
            "poi": None, "poi_low": None, "poi_high": None, "clears_margin": None, "seeds_to_resolve": None,
            "extra_runs": 0, "extra_hours": 0.0, "cells": counts, "testable_cells": len(testable),
            "every_cell": bool(testable) and all(r["verdict"] == "reproduced" for _, r in testable), "note": ""}
    if not cells:
        head.update(verdict="untestable", note="no stored runs for this claim")
        return [head]
    if not testable:
        head.update(verdict="untestable", note="no cell where the compared methods learned their training task")
        return rows + [head]
    usable = [(c, r) for c, r in testable if r["seeds"] >= 2]
    if len(usable) == 1:
        (_, r), = usable
        head.update({k: r[k] for k in ("estimate", "low", "high", "poi", "poi_low", "poi_high", "clears_margin",
                                        "seeds_to_resolve", "extra_runs", "extra_hours")})
        head["verdict"] = r["verdict"]
    elif usable:
        b = bootstrap_mean([c for c, _ in usable])
        head.update(b)
        head["verdict"] = _judge_interval(cells[0].kind, b["low"], b["high"], margin)
        if cells[0].kind == "better":
            head["clears_margin"] = bool(b["estimate"] > margin)
        if head["verdict"] == "inconclusive":
            n = _aggregate_seeds_to_resolve([c for c, _ in usable], cells[0].kind, margin)
            head["seeds_to_resolve"] = n
            if n is not None:
                groups = {g.key: g for c, _ in usable for g in c.groups}
                head["extra_runs"] = sum(max(0, n - g.n) for g in groups.values())
                head["extra_hours"] = float(sum(max(0, n - g.n) * g.wall_s for g in groups.values()) / 3600)
    else:
        head["verdict"] = "inconclusive"
        head["note"] = "one seed in every testable cell: no interval"
    against = [r["cell"] for _, r in testable if r["verdict"] == "contradicted"]
    if against:
        head["verdict"] = "contradicted"
        head["note"] = "contradicted in " + "; ".join(against)
    if len(usable) < len(testable):
        head["note"] = (head["note"] + "; " if head["note"] else "") + \
            f"{len(testable) - len(usable)} one-seed cell(s) left out of the mean"
    return rows + [head]


def _aggregate_seeds_to_resolve(cells: Sequence[Cell], kind: str, margin: float) -> int | None:
    """Seeds per method at which the mean over ``cells`` would be decided: its t-interval (the mean's
    terms, Welch-Satterthwaite) at the observed means and spreads; more than the seeds stored."""
    terms = _mean_terms(cells)
    d = sum(co * float(np.mean(g.values)) for co, g in terms)
    for n in range(min(g.n for _, g in terms) + 1, MAX_SEEDS + 1):
        se, df = _se_df(terms, n)
        if _resolves(kind, d, _t_quantile(df) * se, margin):
            return n
    return None


# ------------------------------------------------------------------ the claims from stored results

def _norm(value: float, oracle: float) -> float:
    return float(value) / max(float(oracle), 1e-9)


def _wall(rs) -> float:
    w = [float(r.get("wall_time_s") or r.get("train_wall_time_s") or float("nan")) for r in rs]
    return float(np.nanmean(w)) if w and not all(math.isnan(v) for v in w) else float("nan")


def _curve_group(key: tuple, label: str, rs: Sequence[dict], metric: str, windows: int | None = None) -> Group:
    """A group of runs scored on their curves (Fig. 6, 7): ``metric`` (``mean`` whole run, ``final`` last
    tenth) per oracle, over the first ``windows`` 2000-frame windows (all of them if ``None``)."""
    from .experiments import complete_curve

    vals, fin, rnd = [], [], []
    for r in rs:
        c = complete_curve(r)
        c = c[:windows] if windows else c
        t = max(1, int(round(len(c) * 0.1)))
        oracle = r["final_eval"]["oracle"]["episodes_per_2000_frames"]
        vals.append(_norm(c.mean() if metric == "mean" else c[-t:].mean(), oracle))
        fin.append(_norm(c[-t:].mean(), oracle))
        rnd.append(_norm(r["final_eval"]["random"]["episodes_per_2000_frames"], oracle))
    learned = float(np.mean(fin)) - float(np.mean(rnd)) > MARGIN
    return Group(key, label, np.asarray(vals, dtype=float), learned,
                 tuple(int(r["config"]["seed"]) for r in rs), _wall(rs))


def fig6_cells(results: Sequence[dict], metric: str = "mean") -> dict[str, list[Cell]]:
    """C1-C5's cells from stored Fig. 6 runs (one scene each)."""
    by: dict = {}
    for r in results:
        c = r.get("config", {})
        if c.get("scene") is None or c.get("scenes"):
            continue
        by.setdefault((c["scene"], int(c["num_goals"]), c["method"]), []).append(r)
    g = {k: _curve_group(("fig6", metric) + k, f"{k[2]} ({k[0]} {k[1]}g)", rs, metric) for k, rs in by.items()}
    cells = sorted({(s, k) for s, k, _ in by})
    out: dict[str, list[Cell]] = {c: [] for c in ("C1", "C2", "C3", "C4", "C5")}
    for s, k in cells:
        for cid, a, b in (("C1", "invdm", "a3c"), ("C4", "mgcl", "a3c")):
            if (s, k, a) in g and (s, k, b) in g:
                out[cid].append(Cell(cid, f"{s} {k} goals", metric, "better", [(1.0, g[(s, k, a)]), (-1.0, g[(s, k, b)])]))
        for other in ("invdm", "mgcl"):
            if (s, k, "invdm+mgcl") in g and (s, k, other) in g:
                out["C5"].append(Cell("C5", f"{s} {k} goals, vs {other}", metric, "better",
                                      [(1.0, g[(s, k, "invdm+mgcl")]), (-1.0, g[(s, k, other)])]))
    for k in sorted({k for _, k in cells}):
        keys = [("Kitchen", k, "invdm"), ("Kitchen", k, "a3c"), ("Bathroom", k, "invdm"), ("Bathroom", k, "a3c")]
        if all(x in g for x in keys):
            out["C2"].append(Cell("C2", f"{k} goals", metric, "better",
                                  [(c, g[x]) for c, x in zip((1.0, -1.0, -1.0, 1.0), keys)]))
    for s in sorted({s for s, _ in cells}):
        keys = [(s, 2, "a3c"), (s, 4, "a3c"), (s, 2, "invdm"), (s, 4, "invdm")]
        if all(x in g for x in keys):
            # A3C must have learned with 2 goals: otherwise it has nothing to drop from
            out["C3"].append(Cell("C3", s, metric, "better", [(c, g[x]) for c, x in zip((1.0, -1.0, -1.0, 1.0), keys)],
                                  needs=[g[keys[0]]]))
    return out


def fig7_claim_cells(results: Sequence[dict], metric: str = "mean") -> dict[str, list[Cell]]:
    """C6 and C7's cells from stored Fig. 7 runs (several scenes each)."""
    from .experiments import (FIG7_BASELINES, FIG7_GOALS, FIG7_METHOD, FIG7_PROPOSED, FIG7_SCALING_GOALS,
                              FIG7_SCENES, _fig7_cell, _fig7_panel, complete_curve, fig7_label)

    rs7 = [r for r in results if r.get("config", {}).get("scenes")]
    out: dict[str, list[Cell]] = {c: [] for c in ("C6a", "C6b", "C6c", "C7a", "C7b")}
    model_runs: dict = {}
    for r in rs7:
        if r["config"].get("method", FIG7_METHOD) != FIG7_METHOD:
            continue
        sc, k, model = _fig7_cell(r)
        for m in (("multibranch", "single-branch") if len(sc) == 1 else (model,)):
            model_runs.setdefault((sc, k, m), []).append(r)

    def group(key, m):
        sc, k, model = key
        return _curve_group(("fig7", m) + key, f"{model} ({len(sc)} scenes, {k}g)", model_runs[key], m)

    four = tuple(FIG7_SCENES)
    for cid, m in (("C6a", metric), ("C6b", "final")):
        for k in FIG7_GOALS:
            a, b = (four, k, "multibranch"), (four, k, "single-branch")
            if a in model_runs and b in model_runs:
                out[cid].append(Cell(cid, f"4 scenes, {k} goals", m, "better", [(1.0, group(a, m)), (-1.0, group(b, m))]))
    one = (four[:1], FIG7_SCALING_GOALS, "multibranch")
    for n in range(2, len(four) + 1):
        key = (four[:n], FIG7_SCALING_GOALS, "multibranch")
        if key in model_runs and one in model_runs:
            out["C6c"].append(Cell("C6c", f"{n} scenes vs 1", metric, "not_worse",
                                   [(1.0, group(key, metric)), (-1.0, group(one, metric))]))
    pairs = {"C7a": [(p, b) for p in FIG7_PROPOSED for b in FIG7_BASELINES],
             "C7b": [("tdvn", "icm")] + [("icm", b) for b in ("dqn+her", "dqn", "a3c")]}
    for k in FIG7_GOALS:
        panel: dict = {}
        for r in _fig7_panel(rs7, k):
            panel.setdefault(fig7_label(r), []).append(r)
        for cid, pp in pairs.items():
            for a, b in pp:
                if a not in panel or b not in panel:
                    continue
                # each pair over the frames both methods' runs have (a baseline cut shorter in frames)
                w = min(len(complete_curve(r)) for r in panel[a] + panel[b])
                ga = _curve_group(("fig7", metric, a, k, w), f"{a} ({k}g)", panel[a], metric, w)
                gb = _curve_group(("fig7", metric, b, k, w), f"{b} ({k}g)", panel[b], metric, w)
                out[cid].append(Cell(cid, f"{k} goals: {a} vs {b}", metric, "better", [(1.0, ga), (-1.0, gb)]))
    return out


def _controls(r: dict) -> dict | None:
    """The held-out part of a Fig. 8 result's stored controls (:mod:`mgvn.generalisation.controls`), if any."""
    c = (r.get("held_out_eval") or {}).get("controls")
    return c.get("held_out") if c else None


def _best_control(r: dict) -> float:
    """The held-out success of a run's best control (``best_control`` names it)."""
    c = _controls(r)
    return float(c[c["best_control"]])


def fig8_claim_cells(results: Sequence[dict], policy: str | None = None) -> dict[str, list[Cell]]:
    """C8's cells from stored Fig. 8 runs, on held-out success; learned = training rooms at
    :data:`FIG8_LEARNED_FRACTION` of the oracle or more.

    Where every run of a cell stores the test's controls, "near random" (C8a) is judged against
    the best of them (the uniform walk, the policy shown another target, a walk with the
    policy's own action frequencies) and "helps" (C8b-d) on each model's success *above* its
    best control (``excess``): only that much can be the target's doing. Runs without stored
    controls are judged on the success rate against the uniform walk. Runs that relabel
    (``GeneralisationConfig.mgcl``) are compared only with runs that relabel too, and their cells say so.
    """
    from .experiments import FIG8_LABELS, FIG8_METHODS, FIG8_POLICY

    policy = policy or FIG8_POLICY
    by: dict = {}
    for r in results:
        if r.get("held_out_eval"):
            by.setdefault((int(r["config"]["rooms"]), r["config"]["method"], bool(r["config"].get("mgcl"))),
                          []).append(r)

    def with_controls(rs):
        return policy == "sampling" and all(_controls(r) is not None for r in rs)

    def group(k, m, excess=False):
        rs = by[(k, m, fam)]
        train = [_norm(r["final_eval"][policy]["episodes_per_2000_frames"],
                       r["final_eval"]["oracle"]["episodes_per_2000_frames"]) for r in rs]
        vals = [(_controls(r)["excess"] if excess else r["held_out_eval"][policy]["success_rate"]) for r in rs]
        label = f"{FIG8_LABELS.get(m, m)}{mgcl} ({k} rooms{', above its controls' if excess else ''})"
        return Group(("fig8", policy, k, m, fam, excess), label, np.asarray(vals, dtype=float),
                     float(np.mean(train)) >= FIG8_LEARNED_FRACTION, tuple(int(r["config"]["seed"]) for r in rs),
                     _wall(rs))

    def control_group(k, m):
        rs = by[(k, m, fam)]
        best = with_controls(rs)
        vals = [(_best_control(r) if best else r["held_out_eval"]["random"]["success_rate"]) for r in rs]
        return Group(("fig8", "control" if best else "random", k, m, fam), f"{'best control' if best else 'random walk'} "
                     f"({k} rooms)", np.asarray(vals, dtype=float), False,
                     tuple(int(r["config"]["seed"]) for r in rs), _wall(rs))

    out: dict[str, list[Cell]] = {c: [] for c in ("C8a", "C8b", "C8c", "C8d")}
    for fam, k in sorted({(f, k) for k, _, f in by}):
        mgcl = ", MgCl" if fam else ""
        for m in ("gen-a3c", "gen-a3c+invdm"):
            if (k, m, fam) in by:
                gm = group(k, m)
                out["C8a"].append(Cell("C8a", f"{k} rooms, {FIG8_LABELS[m]}{mgcl}", "success", "near",
                                       [(1.0, gm), (-1.0, control_group(k, m))], needs=[gm]))

        def pair(a, b):
            excess = with_controls(by[(k, a, fam)]) and with_controls(by[(k, b, fam)])
            return [(1.0, group(k, a, excess)), (-1.0, group(k, b, excess))]

        for cid, m in (("C8b", "gen-a3c+loop"), ("C8c", "gen-a3c+mapper")):
            if (k, m, fam) in by and (k, "gen-a3c", fam) in by:
                out[cid].append(Cell(cid, f"{k} rooms{mgcl}", "success", "better", pair(m, "gen-a3c")))
        best = "gen-a3c+loop+mapper"
        for other in FIG8_METHODS[:-1]:
            if (k, best, fam) in by and (k, other, fam) in by:
                out["C8d"].append(Cell("C8d", f"{k} rooms{mgcl}, vs {FIG8_LABELS[other]}", "success", "better",
                                       pair(best, other)))
    return out


def _load(folder: Path) -> list[dict]:
    return [read_result(p) for p in sorted(folder.glob("*.json"))] if folder.is_dir() else []


def judge_runs(fig6: Sequence[dict] = (), fig7: Sequence[dict] = (), fig8: Sequence[dict] = (),
               metric: str = "mean") -> list[dict]:
    """Every claim, C1-C8, judged from result dicts already loaded (see :func:`judge` for the records)."""
    if metric not in ("mean", "final"):
        raise ValueError(f"metric must be 'mean' or 'final', got {metric!r}")
    cells: dict[str, list[Cell]] = {}
    cells.update(fig6_cells(fig6, metric))
    cells.update(fig7_claim_cells(fig7, metric))
    cells.update(fig8_claim_cells(fig8))
    out = []
    for claim in TEXTS:
        out += judge_claim(claim, cells.get(claim, []))
    return out


def judge(results_root: str | Path | None = None, metric: str = "mean",
          folders: dict[str, str] | None = None) -> list[dict]:
    """Every claim, C1-C8, judged from the stored grids under ``results_root`` (default: the committed
    ``results/``): one record per claim and cell, then the claim's own record (``cell == "all"``).

    Each record: ``claim``, ``text``, ``cell``, ``level`` (``cell`` or ``claim``), ``metric``, ``kind``,
    ``estimate``, ``low``, ``high`` (the 95% interval), ``margin``, ``seeds`` (the fewest of a method in the
    cell), ``verdict`` (one of :data:`VERDICTS`), ``clears_margin``, ``poi`` / ``poi_low`` / ``poi_high``
    (probability of improvement), ``seeds_to_resolve``, ``extra_runs`` and ``extra_hours`` (what those seeds
    would cost at the stored runs' wall time), ``note``; a claim's record also has ``cells`` (the count of
    each cell verdict), ``testable_cells`` and ``every_cell``. ``metric``: ``mean`` (whole run: speed and
    reward, the default) or ``final`` (last tenth) for Fig. 6 and 7. ``folders`` maps ``fig6``, ``fig7``,
    ``fig8`` to other folders under the root. A damaged result file raises :class:`ResultFileError`.
    """
    from .experiments import RESULTS_DIR

    root = Path(RESULTS_DIR if results_root is None else results_root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such results folder")
    names = {"fig6": "fig6", "fig7": "fig7", "fig8": "fig8", **(folders or {})}
    return judge_runs(*(_load(root / names[f]) for f in ("fig6", "fig7", "fig8")), metric=metric)


def _pct(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:+.1f}"


def verdict_label(rec: dict) -> str:
    """``reproduced``, ``reproduced (below the margin)``, ... with the cell counts of a claim."""
    v = rec["verdict"]
    if v == "reproduced" and rec.get("clears_margin") is False:
        v += " (below the margin)"
    if rec["level"] == "claim" and rec.get("cells"):
        n = sum(rec["cells"].values())
        v += f"; cells: " + ", ".join(f"{rec['cells'][k]} {k}" for k in VERDICTS if rec["cells"][k]) + f" of {n}"
    return v


def select(records: Sequence[dict], claims: Sequence[str] | str | None = None, level: str = "claim") -> list[dict]:
    """The records of ``claims`` (ids or a prefix such as ``"C8"``; all if ``None``) at ``level``
    (``claim``, ``cell`` or ``all``)."""
    if isinstance(claims, str):
        claims = [c for c in TEXTS if c.startswith(claims)]
    return [r for r in records if (level == "all" or r["level"] == level) and (claims is None or r["claim"] in claims)]


def interval_text(r: dict) -> str:
    """A record's estimate and 95% interval in points, ``+1.9 [+0.2, +3.6]`` (the estimate alone without one)."""
    est = _pct(r["estimate"])
    return est if math.isnan(r["low"]) else f"{est} [{_pct(r['low'])}, {_pct(r['high'])}]"


def format_table(records: Sequence[dict], level: str = "claim", claims: Sequence[str] | str | None = None,
                 text: bool = False) -> str:
    """A markdown table of the records of ``claims`` at ``level`` (see :func:`select`): verdict, estimate with
    its 95% interval (% of the oracle; Fig. 8: points of success), probability of improvement, and the cell
    verdicts of a claim or the seeds of a cell; ``text`` adds the paper's claim in words."""
    rows = select(records, claims, level)
    by_claim = level == "claim"
    head = ["claim"] + (["the paper says"] if text else []) + ([] if by_claim else ["cell"]) + \
        ["verdict", "estimate [95% interval]", "P(improvement)", "cells" if by_claim else "seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        poi = "" if r["poi"] is None else (f"{r['poi']:.2f}" + ("" if r["poi_low"] is None else
                                                               f" [{r['poi_low']:.2f}, {r['poi_high']:.2f}]"))
        v = r["verdict"] + (" (below the margin)" if r["verdict"] == "reproduced" and r.get("clears_margin") is False
                            else "")
        if r["verdict"] == "inconclusive" and r["seeds_to_resolve"]:
            v += f"; {r['seeds_to_resolve']} seeds would decide it"
        if r["level"] == "claim" and r.get("cells"):
            last = ", ".join(f"{r['cells'][k]} {k}" for k in VERDICTS if r["cells"][k])
        else:
            last = str(r["seeds"])
        cols = [r["claim"]] + ([r["text"]] if text else []) + ([] if by_claim else [r["cell"]]) + \
            [f"**{v}**", interval_text(r), poi, last]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines)


def compare_verdicts(columns: dict[str, Sequence[dict]], claims: Sequence[str] | str | None = None) -> str:
    """A markdown table of the claims' verdicts side by side: ``columns`` maps a heading to records."""
    names = list(columns)
    by = {n: {r["claim"]: r for r in select(recs, claims)} for n, recs in columns.items()}
    ids = [c for c in TEXTS if all(c in by[n] for n in names)]
    lines = ["| claim | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for c in ids:
        lines.append(f"| {c} | " + " | ".join(
            f"{verdict_label(by[n][c])} ({_pct(by[n][c]['estimate'])}"
            + ("" if math.isnan(by[n][c]["low"]) else f", [{_pct(by[n][c]['low'])}, {_pct(by[n][c]['high'])}]")
            + ")" for n in names) + " |")
    return "\n".join(lines)


def resolution_costs(records: Sequence[dict]) -> list[dict]:
    """The inconclusive cells, cheapest to resolve first: seeds that would decide each, runs and hours."""
    rows = [r for r in records if r["level"] == "cell" and r["verdict"] == "inconclusive" and r["seeds_to_resolve"]]
    return sorted(rows, key=lambda r: (r["extra_hours"], r["claim"], r["cell"]))


def to_json(records: Sequence[dict]) -> str:
    import json

    return json.dumps(finite([dict(r) for r in records]), indent=1)

