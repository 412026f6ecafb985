"""The paper's figures as grids of runs, and their analysis (Fig. 6, Fig. 7, Fig. 8).

The claims C1-C8 judged on these grids live in :mod:`mgvn.claims`.

Each (configuration, seed) run writes its own JSON result file: the learning
curve (episodes per 2000 frames against frames), the final evaluation of the
trained policy, the goals, the configuration and its hash, and provenance (git
commit, package versions, machine, wall time). The runner lives in
:mod:`mgvn.runner` and is re-exported here: rerunning a grid skips finished runs
of the same configuration and refuses another configuration under the same
name; an interrupted run resumes from its checkpoint; several runners (local
processes, or :class:`~mgvn.runner.RayExecutor` on a cluster) can share one
output folder.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from .a3c import METHODS, A3CConfig
from .claims import MARGIN
from .runs import read_result
from .runner import (LocalExecutor, RayExecutor, RunConflictError, _finite, _run_job,  # noqa: F401  (re-exported)
                     _write_json_atomic, evaluate_policy, evaluate_scenes, final_checkpoint_path, grid_status,
                     make_executor, provenance, read_events, run_grid, run_identity, run_name, run_one)

RESULTS_DIR = Path(__file__).resolve().parent.parent / "results"  # the committed full-budget results
FIG6_SCENES = ("Bathroom", "Bedroom", "Kitchen", "LivingRoom")
FIG6_GOALS = (2, 4)
FIG6_METHODS = tuple(METHODS)
# Training frames per scene for the stored full-budget grid (see results/fig6/README.md).
FIG6_FRAMES = {"Bathroom": 300_000, "Bedroom": 600_000, "LivingRoom": 600_000, "Kitchen": 900_000}


def fig6_grid(frames: dict[str, int], seeds: Iterable[int] = (0, 1, 2), scenes: Sequence[str] = FIG6_SCENES,
              goal_counts: Sequence[int] = FIG6_GOALS, methods: Sequence[str] = FIG6_METHODS,
              **overrides) -> list[A3CConfig]:
    """The configurations of Fig. 6: scenes x goal counts x methods x seeds.

    ``frames`` gives the training frames per scene; ``overrides`` set any
    other :class:`A3CConfig` field for every run.
    """
    out = []
    # seeds outermost: a grid cut short still has every cell for the first seeds
    for seed in seeds:
        for scene in scenes:
            for k in goal_counts:
                for method in methods:
                    cfg = A3CConfig(scene=scene, num_goals=k, method=method, seed=seed,
                                    total_frames=int(frames[scene]), **overrides)
                    cfg.validate()
                    out.append(cfg)
    return out


def load_results(out_dir: str | Path) -> list[dict]:
    """Every result file under ``out_dir`` (not its checkpoints); a damaged one raises
    :class:`mgvn.claims.ResultFileError` naming it."""
    return [read_result(p) for p in sorted(Path(out_dir).glob("*.json"))]


def _run_cell(result: dict) -> tuple[str, str]:
    """A stored run's row and column in :func:`seeds_table`: (cell, method or model)."""
    c = result.get("config", {})
    if c.get("rooms") is not None and c.get("method", "").startswith("gen-"):
        return f"{int(c['rooms'])} rooms", FIG8_LABELS.get(c["method"], c["method"])
    if c.get("scenes"):
        return f"{len(c['scenes'])} scene{'s' * (len(c['scenes']) > 1)}, {c['num_goals']} goals", fig7_label(result)
    return f"{c.get('scene')} {c.get('num_goals')} goals", str(c.get("method"))


def seeds_table(results: Sequence[dict]) -> str:
    """The stored runs as a markdown table of cells by methods, each entry the seeds stored
    (``0-2`` for seeds 0, 1 and 2; ``—`` for none)."""
    seeds: dict = {}
    for r in results:
        row, col = _run_cell(r)
        seeds.setdefault(row, {}).setdefault(col, set()).add(int(r.get("config", {}).get("seed", r.get("seed", 0))))
    cols = sorted({c for v in seeds.values() for c in v}, key=lambda c: (len(c), c))

    def span(s):
        s = sorted(s)
        return f"{s[0]}-{s[-1]}" if len(s) > 2 and s == list(range(s[0], s[-1] + 1)) else ", ".join(map(str, s))

    lines = ["| cell | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    lines += [f"| {row} | " + " | ".join(span(seeds[row][c]) if c in seeds[row] else "—" for c in cols) + " |"
              for row in sorted(seeds, key=lambda x: (len(x.split()[0]) if x[0].isdigit() else 0, x))]
    return "\n".join(lines) if seeds else "No stored runs."


def complete_curve(result: dict) -> np.ndarray:
    """A stored run's curve without a last, partly filled 2000-frame window.

    Asynchronous workers may overshoot the frame budget by a rollout or two; the
    window those frames open holds only a few of them and would read as a collapse.
    """
    c = np.asarray(result["curve"], dtype=float)
    return c[:max(1, min(len(c), int(result.get("frames", 2000 * len(c))) // 2000))]


def curves_by_method(results: Sequence[dict], scene: str, num_goals: int, smooth: int = 5) -> dict:
    """``method -> (frames (T,), curves (S, T))`` for one Fig. 6 panel, truncated to the shortest run.

    ``smooth`` averages each curve over that many consecutive 2000-frame windows.
    """
    out = {}
    for method in FIG6_METHODS:
        rs = [r for r in results if r["config"]["scene"] == scene and r["config"]["num_goals"] == num_goals
              and r["config"]["method"] == method]
        if not rs:
            continue
        out[method] = _stack_stored([complete_curve(r) for r in rs], rs[0]["curve_frames"], smooth)
    return out


def smooth_curve(curve: Sequence[float], window: int = 5) -> np.ndarray:
    """Moving average over ``window`` consecutive 2000-frame windows (``valid`` part only)."""
    c = np.asarray(curve, dtype=float)
    if window <= 1 or len(c) < window:
        return c
    return np.convolve(c, np.ones(window) / window, mode="valid")


def _stack_stored(raw: Sequence[np.ndarray], curve_frames: Sequence[int], smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """Stored runs' curves ``raw`` as ``(frames (T,), curves (S, T))``: cut to the shortest, smoothed."""
    n = min(len(c) for c in raw)
    c = np.array([smooth_curve(x[:n], smooth) for x in raw])
    return np.asarray(curve_frames[:n])[n - c.shape[1]:], c


def stack_curves(results: Sequence, window: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Live runs (:class:`mgvn.a3c.TrainResult`) as ``(frames (T,), values (S, T))`` for plotting.

    Curves are smoothed with :func:`smooth_curve` and cut to the shortest run.
    """
    curves = [smooth_curve(r.curve, window) for r in results]
    n = min(len(c) for c in curves)
    frames = np.asarray(results[0].curve_frames, dtype=float)
    frames = frames[len(frames) - len(smooth_curve(results[0].curve, window)):][:n]
    return frames, np.array([c[:n] for c in curves])


# ------------------------------------------------------------------ Fig. 6 analysis

def run_scores(result: dict, tail: float = 0.1) -> dict:
    """Scalar summaries of one run's curve, in episodes per 2000 frames.

    ``final``: mean over the last ``tail`` of training (the reward reached);
    ``mean``: mean over all of training (the area under the curve / frames: speed
    and reward together); ``oracle``: the shortest-path policy on the same goals.
    """
    c = complete_curve(result)
    n = max(1, int(round(len(c) * tail)))
    return {"final": float(c[-n:].mean()), "mean": float(c.mean()),
            "oracle": float(result["final_eval"]["oracle"]["episodes_per_2000_frames"]),
            "random": float(result["final_eval"]["random"]["episodes_per_2000_frames"])}


def frames_to_reach(result: dict, fraction: float = 0.25, window: int = 5) -> int | None:
    """The first training frame at which a stored run's curve reaches ``fraction`` of the oracle.

    The curve is :func:`complete_curve`, smoothed over ``window`` windows
    (:func:`smooth_curve`); a smoothed value is dated by the last of its windows.
    ``None`` if the curve never gets there.
    """
    if fraction <= 0:
        raise ValueError(f"fraction must be positive, got {fraction}")
    raw = complete_curve(result)
    c = smooth_curve(raw, window)
    frames = np.asarray(result["curve_frames"])[:len(raw)][len(raw) - len(c):]
    hit = np.flatnonzero(c >= fraction * result["final_eval"]["oracle"]["episodes_per_2000_frames"])
    return int(frames[hit[0]]) if len(hit) else None


def _std(values) -> float:
    """Sample standard deviation over seeds (``ddof=1``); NaN for a single seed."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")


def _summarise_cells(groups: dict) -> dict:
    """``cell -> [run_scores(...), ...]`` as ``cell -> {"final": (mean, std, n), "mean": (...), "oracle": mean}``."""
    out = {}
    for key, rows in groups.items():
        out[key] = {m: (float(np.mean([x[m] for x in rows])), _std([x[m] for x in rows]), len(rows))
                    for m in ("final", "mean")}
        out[key]["oracle"] = float(np.mean([x["oracle"] for x in rows]))
    return out


def cell_scores(results: Sequence[dict]) -> dict:
    """``(scene, num_goals, method) -> {"final": (mean, std, n), "mean": (...), "oracle": ...}`` over seeds.

    ``std`` is the sample standard deviation over seeds (``ddof=1``).
    """
    groups: dict = {}
    for r in results:
        c = r["config"]
        groups.setdefault((c["scene"], c["num_goals"], c["method"]), []).append(run_scores(r))
    return _summarise_cells(groups)


def rerun_within_spread(stored: Sequence[dict], rerun: Sequence[dict]) -> list[dict]:
    """Does a rerun of stored cells learn as the stored runs did? One row per cell and metric.

    For each ``(scene, num_goals, method)`` cell present in both, and each of
    :func:`run_scores`'s ``mean`` (whole run) and ``final`` (last tenth): the stored
    runs' mean, sample std and min-max over seeds, the rerun's mean and std, and
    ``within``: whether the rerun's mean lies within the stored runs' min-max.
    """
    def by_cell(results):
        groups: dict = {}
        for r in results:
            c = r["config"]
            groups.setdefault((c["scene"], c["num_goals"], c["method"]), []).append(run_scores(r))
        return groups

    a, b = by_cell(stored), by_cell(rerun)
    rows = []
    for key in sorted(set(a) & set(b), key=lambda k: (k[0], k[1], FIG6_METHODS.index(k[2]) if k[2] in FIG6_METHODS else 99)):
        for metric in ("mean", "final"):
            old, new = [x[metric] for x in a[key]], [x[metric] for x in b[key]]
            rows.append({"scene": key[0], "num_goals": key[1], "method": key[2], "metric": metric,
                         "stored_mean": float(np.mean(old)), "stored_std": _std(old), "stored_min": float(min(old)),
                         "stored_max": float(max(old)), "stored_n": len(old), "rerun_mean": float(np.mean(new)),
                         "rerun_std": _std(new), "rerun_n": len(new),
                         "within": bool(min(old) <= np.mean(new) <= max(old))})
    return rows


def pilot_scores(results: Sequence[dict], field: str = "invdm_coef") -> list[dict]:
    """A pilot over one configuration field: one row per value of ``config[field]``, sorted by it.

    Each row: ``value``, ``seeds``, the whole-run and last-tenth scores (:func:`run_scores`'s
    ``mean`` and ``final``) as mean and sample std over seeds, ``oracle``, ``best`` (the
    highest whole-run mean) and ``tie`` (within :data:`MARGIN` of the oracle of the best,
    but not the best).
    """
    groups: dict = {}
    for r in results:
        groups.setdefault(r["config"][field], []).append(r)
    rows = []
    for value in sorted(groups):
        scores = [run_scores(r) for r in groups[value]]
        rows.append({"value": value, "seeds": sorted(r["config"]["seed"] for r in groups[value]),
                     **{m: (float(np.mean([s[m] for s in scores])), _std([s[m] for s in scores]))
                        for m in ("mean", "final")},
                     "oracle": float(np.mean([s["oracle"] for s in scores]))})
    if rows:
        top = max(rows, key=lambda row: row["mean"][0])
        for row in rows:
            row["best"] = row is top
            row["tie"] = row is not top and top["mean"][0] - row["mean"][0] <= MARGIN * top["oracle"]
    return rows


# ------------------------------------------------------------------ Fig. 7: several scenes, one agent

FIG7_SCENES = FIG6_SCENES  # the order in which the scaling study adds scenes (the paper's order, Sec. V)
FIG7_GOALS = (2, 4)  # goals per scene with all four scenes (Sec. V-C)
FIG7_SCALING = (1, 2, 3, 4)  # numbers of scenes in the scaling study, 4 goals per scene
FIG7_SCALING_GOALS = 4
FIG7_METHOD = "invdm+mgcl"
FIG7_MODELS = {"single-branch": False, "multibranch": True}  # name -> A3CConfig.multibranch
# The methods fig7_grid can list: the paper's InvDM+MgCl, its A3C baseline, ICM (A3C with the curiosity
# module, mgvn.baselines.icm), the DQN baselines (mgvn.baselines.dqn) and TdVN (mgvn.baselines.tdvn).
# ICM and DQN are one network for every scene, as their papers have them; TdVN has its own scene-specific
# layers. Each of these is one run per cell, listed with the single-branch model.
FIG7_METHODS = ("invdm+mgcl", "a3c", "icm", "dqn", "dqn+her", "tdvn")
FIG7_DQN_METHODS = ("dqn", "dqn+her")
FIG7_SINGLE_BRANCH_ONLY = ("icm", *FIG7_DQN_METHODS, "tdvn")
# C7: the proposed model against the baselines, all four scenes, each goal count of FIG7_GOALS.
# The paper's order (Sec. V-C): InvDM+MgCl (multi- and single-branch) > TdVN > ICM > DQN+HER, DQN, A3C.
FIG7_BASELINES = ("tdvn", "icm", "dqn+her", "dqn", "a3c")
FIG7_PROPOSED = ("invdm+mgcl multibranch", "invdm+mgcl single-branch")
# Training frames per run by number of scenes, sized by the pilot in results/pilot-fig7/ with the rule
# stated there before it ran (size_fig7_frames): the better model (single-branch) reaches 90% of its best
# at 946,000 frames, 1,000,000 rounded up; at the pilot's speeds the 27 runs would exceed 8 hours, so the
# four-scene length is cut to 900,000 (7.5 hours), and the other numbers of scenes follow by their share.
# tests/test_multiscene.py checks that these are what the rule gives for the stored pilot.
FIG7_FRAMES = {1: 200_000, 2: 400_000, 3: 700_000, 4: 900_000}
# The baselines' four-scene runs that the rule of size_fig7_baseline_frames cut: at the speeds of
# benchmarks/results/learners.json the 30 baseline runs at FIG7_FRAMES[4] would take 11.5 hours, so DQN
# and DQN+HER train 700,000 frames (9.7 hours in all); the other baselines train FIG7_FRAMES.
# (That file's DQN speeds are too high: it timed 8,000 frames before DQN's first gradient step, see
# benchmarks/bench_learners.py; the frames stand, as the grid's runs were stored at them.)
# tests/test_multiscene.py checks that these are what the rule gives for the stored benchmark.
FIG7_BASELINE_FRAMES = {"dqn": 700_000, "dqn+her": 700_000}


def fig7_grid(frames: dict[int, int] | None = None, seeds: Iterable[int] = (0, 1, 2),
              goal_counts: Sequence[int] = FIG7_GOALS, scaling: Sequence[int] = FIG7_SCALING,
              models: Sequence[str] = tuple(FIG7_MODELS), scenes: Sequence[str] = FIG7_SCENES,
              methods: Sequence[str] = (FIG7_METHOD,), **overrides) -> list:
    """The configurations of Fig. 7 (Sec. V-C): one agent in several scenes at once, InvDM+MgCl by default.

    Two parts, each for every model of ``models`` (``single-branch``, ``multibranch``) and seed:

    - all of ``scenes`` with each goal count of ``goal_counts`` goals per scene;
    - the scaling study: the first ``k`` of ``scenes`` for each ``k`` in ``scaling``,
      :data:`FIG7_SCALING_GOALS` goals per scene.

    A configuration in both parts (all scenes, 4 goals) is listed once, and so is the one-scene
    point of the scaling study: with one scene the multibranch network has one branch, the
    single-branch network, so it is the single-branch run (the analysis uses it for both).
    ``frames`` maps the number of scenes to training frames per run (default
    :data:`FIG7_FRAMES`, sized by the pilot, with :data:`FIG7_BASELINE_FRAMES` for those baselines'
    runs in the four scenes of :data:`FIG7_SCENES`: the stored grid); ``overrides`` set any other
    :class:`A3CConfig` field for every run.

    ``methods`` (of :data:`FIG7_METHODS`) adds baselines: an A3C method (``a3c``, ``icm``) is an
    :class:`A3CConfig`; ``dqn`` and ``dqn+her`` are :class:`~mgvn.baselines.dqn.DQNConfig` runs
    with one environment per scene, taking those ``overrides`` that are DQNConfig fields; ``tdvn`` is a
    :class:`~mgvn.baselines.tdvn.TdVNConfig` run (16 environments), taking its fields of ``overrides``. The
    methods of :data:`FIG7_SINGLE_BRANCH_ONLY` are listed once, for the ``single-branch`` model,
    and only when it is among ``models``.
    """
    from .baselines.dqn import DQNConfig
    from .baselines.tdvn import TdVNConfig

    unknown = [m for m in methods if m not in FIG7_METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown} (choose from {', '.join(FIG7_METHODS)})")
    dqn_fields = {f.name for f in dataclasses.fields(DQNConfig)}
    dqn_overrides = {k: v for k, v in overrides.items() if k in dqn_fields}
    tdvn_fields = {f.name for f in dataclasses.fields(TdVNConfig)}
    tdvn_overrides = {k: v for k, v in overrides.items() if k in tdvn_fields}
    cut = FIG7_BASELINE_FRAMES if frames is None else {}  # explicit frames hold for every method
    frames = dict(FIG7_FRAMES if frames is None else frames)
    unknown = [m for m in models if m not in FIG7_MODELS]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown} (choose from {', '.join(FIG7_MODELS)})")
    bad = [k for k in scaling if not 1 <= k <= len(scenes)]
    if bad:
        raise ValueError(f"scaling: numbers of scenes must be in 1..{len(scenes)}, got {bad}")
    parts = [(tuple(scenes), k) for k in goal_counts] + [(tuple(scenes[:k]), FIG7_SCALING_GOALS) for k in scaling]
    missing = sorted({len(sc) for sc, _ in parts} - set(frames))
    if missing:
        raise ValueError(f"frames gives no training frames for {missing} scene(s) (it gives {sorted(frames)})")
    out, seen = [], set()
    for seed in seeds:  # seeds outermost: a grid cut short still has every cell for the first seeds
        for sc, k in parts:
            for method in methods:
                for model in models:
                    multibranch = FIG7_MODELS[model] and len(sc) > 1
                    if method in FIG7_SINGLE_BRANCH_ONLY and FIG7_MODELS[model]:
                        continue
                    key = (sc, k, method, multibranch, seed)
                    if key in seen:
                        continue
                    seen.add(key)
                    n = int(cut[method] if method in cut and sc == tuple(FIG7_SCENES) else frames[len(sc)])
                    if method == "tdvn":
                        cfg = TdVNConfig(scenes=sc, num_goals=k, seed=seed, total_frames=n, **tdvn_overrides)
                    elif method in FIG7_DQN_METHODS:
                        cfg = DQNConfig(scenes=sc, num_goals=k, method=method, seed=seed, num_envs=len(sc),
                                        total_frames=n, **dqn_overrides)
                    else:
                        cfg = A3CConfig(scenes=sc, num_goals=k, method=method, multibranch=multibranch, seed=seed,
                                        total_frames=n, **overrides)
                    cfg.validate()
                    out.append(cfg)
    return out


# The pilot that sized FIG7_FRAMES (results/pilot-fig7/README.md): both models, all four scenes, 4 goals
# per scene, a seed the grid does not use (10), trained to 2.4M frames (the four scenes' Fig. 6 budgets).
FIG7_BUDGET_HOURS = 8.0  # the InvDM+MgCl grid's compute aim on this machine (the baselines have their own)


def plateau_frame(result: dict, fraction: float = 0.9, window: int = 25) -> int | None:
    """The first training frame at which a stored run's curve reaches ``fraction`` of its own best.

    The curve is :func:`complete_curve` smoothed over ``window`` 2000-frame windows
    (:func:`smooth_curve`, 50,000 frames by default); its best is the highest smoothed value, and
    a smoothed value is dated by the last of its windows. ``None`` for a curve that never
    rises above zero.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    raw = complete_curve(result)
    c = smooth_curve(raw, window)
    if c.max() <= 0:
        return None
    frames = np.asarray(result["curve_frames"])[:len(raw)][len(raw) - len(c):]
    return int(frames[np.flatnonzero(c >= fraction * c.max())[0]])


def size_fig7_frames(pilot: Sequence[dict], budget_hours: float = FIG7_BUDGET_HOURS, seeds: int = 3,
                     step: int = 100_000, fraction: float = 0.9, window: int = 25) -> dict:
    """The rule that turns the Fig. 7 pilot into training frames per number of scenes.

    ``pilot``: one InvDM+MgCl run of each model in :data:`FIG7_MODELS`, all four scenes,
    :data:`FIG7_SCALING_GOALS` goals per scene. The rule, in order:

    1. the better model is the one with the higher whole-run score (:func:`run_scores` ``mean``);
    2. ``plateau``: its :func:`plateau_frame` (``fraction`` of its best, smoothed over ``window``),
       rounded up to a multiple of ``step``; that is the frames of a four-scene run;
    3. ``k`` scenes train the same share of it as the first ``k`` scenes' Fig. 6 budgets
       (:data:`FIG6_FRAMES`) are of all four, rounded up to ``step``;
    4. the cost is :func:`fig7_grid`'s runs for ``seeds`` seeds at the frames per second each model
       measured in the pilot (training wall time); if it exceeds ``budget_hours``, the four-scene
       frames are cut to the largest multiple of ``step`` that fits (``cut`` is then True), the
       others following by step 3.

    Returns ``better``, ``plateau`` (the frame of step 2, before rounding), ``fps`` (model ->
    frames per second), ``frames`` (number of scenes -> frames), ``hours`` (the grid's estimated
    compute) and ``cut``.
    """
    by_model = {}
    for r in pilot:
        c = r["config"]
        if tuple(c["scenes"]) != tuple(FIG7_SCENES) or c["num_goals"] != FIG7_SCALING_GOALS:
            raise ValueError(f"{r['name']}: the pilot is all four scenes with {FIG7_SCALING_GOALS} goals each")
        by_model["multibranch" if c.get("multibranch") else "single-branch"] = r
    if set(by_model) != set(FIG7_MODELS):
        raise ValueError(f"the pilot needs one run of each model ({', '.join(FIG7_MODELS)}), got {sorted(by_model)}")
    better = max(by_model, key=lambda m: run_scores(by_model[m])["mean"])
    plateau = plateau_frame(by_model[better], fraction, window)
    if plateau is None:
        raise ValueError(f"the better model ({better}) never learned in the pilot: no plateau to size by")
    fps = {m: r["frames"] / r["train_wall_time_s"] for m, r in by_model.items()}
    total = sum(FIG6_FRAMES[s] for s in FIG7_SCENES)
    share = {k: sum(FIG6_FRAMES[s] for s in FIG7_SCENES[:k]) / total for k in FIG7_SCALING}

    def frames_for(four: int) -> dict[int, int]:
        return {k: max(step, -(-int(round(four * share[k])) // step) * step) for k in FIG7_SCALING}

    def hours(frames: dict[int, int]) -> float:
        cfgs = fig7_grid(frames, seeds=range(seeds))
        return sum(c.total_frames / fps["multibranch" if c.multibranch else "single-branch"] for c in cfgs) / 3600

    four = -(-plateau // step) * step
    cut = hours(frames_for(four)) > budget_hours
    while cut and four > step and hours(frames_for(four)) > budget_hours:
        four -= step
    frames = frames_for(four)
    return {"better": better, "plateau": plateau, "fps": fps, "frames": frames, "hours": hours(frames), "cut": cut}


FIG7_BASELINE_BUDGET_HOURS = 10.0  # the baselines' compute aim on this machine


def size_fig7_baseline_frames(four_scene_frames: int, fps: dict[str, float],
                              budget_hours: float = FIG7_BASELINE_BUDGET_HOURS, seeds: int = 3,
                              step: int = 100_000) -> dict:
    """The rule for the baselines' frames in Fig. 7 (all four scenes, each goal count of :data:`FIG7_GOALS`).

    Every baseline of :data:`FIG7_BASELINES` trains ``four_scene_frames``, the frames of the
    InvDM+MgCl runs it is compared with (the paper's x-axis is frames). If the runs
    (baselines x goal counts x ``seeds``) at ``fps`` (method -> frames per second, e.g.
    ``benchmarks/results/learners.json``) exceed ``budget_hours``, DQN and DQN+HER, the
    methods that cost most per frame, are cut together to the largest multiple of ``step``
    that fits; their curves then end early, and C7 compares each pair over the frames both have.

    Returns ``frames`` (method -> frames), ``hours`` and ``cut``; raises ``ValueError`` when
    even ``step`` frames of DQN do not fit.
    """
    missing = [m for m in FIG7_BASELINES if m not in fps]
    if missing:
        raise ValueError(f"no frames per second for {', '.join(missing)}")
    runs = seeds * len(FIG7_GOALS)

    def hours(frames):
        return runs * sum(frames[m] / fps[m] for m in FIG7_BASELINES) / 3600

    frames = {m: int(four_scene_frames) for m in FIG7_BASELINES}
    cut = hours(frames) > budget_hours
    if cut:
        dqn = -(-int(four_scene_frames) // step) * step
        while dqn > step and hours({**frames, **{m: dqn for m in FIG7_DQN_METHODS}}) > budget_hours:
            dqn -= step
        frames.update({m: min(dqn, int(four_scene_frames)) for m in FIG7_DQN_METHODS})
        if hours(frames) > budget_hours:
            raise ValueError(f"the baselines do not fit {budget_hours} hours even with DQN at {step:,} frames "
                             f"({hours(frames):.1f} hours)")
    return {"frames": frames, "hours": hours(frames), "cut": cut}


def _fig7_cell(result: dict) -> tuple[tuple[str, ...], int, str]:
    c = result["config"]
    return tuple(c["scenes"]), int(c["num_goals"]), "multibranch" if c.get("multibranch") else "single-branch"


def fig7_cells(results: Sequence[dict], method: str = FIG7_METHOD) -> dict:
    """``(scenes, goals per scene, model) -> {"final": (mean, std, n), "mean": (...), "oracle": ...}`` over seeds.

    Only results of ``method`` with several scenes' fields (``config["scenes"]``) count. A
    one-scene run is the cell of both models (the two networks coincide there, see :func:`fig7_grid`).
    """
    groups: dict = {}
    for r in results:
        if not r.get("config", {}).get("scenes") or r["config"].get("method", FIG7_METHOD) != method:
            continue
        sc, k, model = _fig7_cell(r)
        for m in (FIG7_MODELS if len(sc) == 1 else (model,)):
            groups.setdefault((sc, k, m), []).append(run_scores(r))
    return _summarise_cells(groups)


def fig7_curves(results: Sequence[dict], scenes: Sequence[str], num_goals: int, smooth: int = 5,
                scene: str | None = None, method: str = FIG7_METHOD) -> dict:
    """``model -> (frames (T,), curves (S, T))`` for one Fig. 7 panel, truncated to the shortest run.

    ``scene=None``: the overall curve (episodes per 2000 frames over all scenes' goals, the
    paper's metric); a scene's name: the episodes of that scene's environments in the same
    2000-frame windows of the run (the scene curves add up to the overall one). Only the
    results of ``method`` count.
    """
    out = {}
    for model in FIG7_MODELS:
        rs = [r for r in results if r.get("config", {}).get("scenes") and r["config"].get("method", FIG7_METHOD) == method
              and _fig7_cell(r)[:2] == (tuple(scenes), num_goals)
              and (_fig7_cell(r)[2] == model or len(scenes) == 1)]
        if not rs:
            continue
        raw = [complete_curve(r) if scene is None else
               np.asarray(r["scene_curves"][scene], dtype=float)[:len(complete_curve(r))] for r in rs]
        out[model] = _stack_stored(raw, rs[0]["curve_frames"], smooth)
    return out


def fig7_label(result: dict) -> str:
    """A Fig. 7 run's line in the comparison: its method, and the model for InvDM+MgCl."""
    c = result["config"]
    method = c.get("method", FIG7_METHOD)
    return f"{method} {'multibranch' if c.get('multibranch') else 'single-branch'}" if method == FIG7_METHOD else method


def _fig7_panel(results: Sequence[dict], num_goals: int) -> list[dict]:
    """The runs of one comparison panel of Fig. 7: all four scenes, ``num_goals`` goals each, any method."""
    return [r for r in results if r.get("config", {}).get("scenes")
            and tuple(r["config"]["scenes"]) == tuple(FIG7_SCENES) and r["config"]["num_goals"] == num_goals]


def fig7_method_scores(results: Sequence[dict], num_goals: int, tail: float = 0.1,
                       methods: Sequence[str] | None = None) -> dict:
    """The methods' scores in all four scenes with ``num_goals`` goals each, over the frames all runs have.

    Returns ``{"frames": F, "methods": {label: {"mean": (mean, std, n), "final": (...), "oracle": ...}}}``
    (labels by :func:`fig7_label`; std over seeds with ``ddof=1``). Every run is scored over its
    first ``F`` frames, the length of the panel's shortest run (a baseline cut shorter in frames
    shortens the range for all): ``mean`` over them, ``final`` over their last ``tail``.
    ``methods``: only these labels (default: every method of the panel).
    """
    rs = [r for r in _fig7_panel(results, num_goals) if methods is None or fig7_label(r) in methods]
    if not rs:
        return {"frames": 0, "methods": {}}
    n = min(len(complete_curve(r)) for r in rs)
    t = max(1, int(round(n * tail)))
    groups: dict = {}
    for r in rs:
        c = complete_curve(r)[:n]
        groups.setdefault(fig7_label(r), []).append(
            {"mean": float(c.mean()), "final": float(c[-t:].mean()),
             "oracle": float(r["final_eval"]["oracle"]["episodes_per_2000_frames"])})
    return {"frames": 2000 * n, "methods": _summarise_cells(groups)}


def fig7_method_curves(results: Sequence[dict], num_goals: int, smooth: int = 5) -> dict:
    """``label -> (frames (T,), curves (S, T))``: Fig. 7's panel with all methods, all four scenes, ``num_goals`` each.

    Labels by :func:`fig7_label`; each method's curves are cut to its shortest run and
    smoothed over ``smooth`` 2000-frame windows.
    """
    groups: dict = {}
    for r in _fig7_panel(results, num_goals):
        groups.setdefault(fig7_label(r), []).append(r)
    return {label: _stack_stored([complete_curve(r) for r in rs], rs[0]["curve_frames"], smooth)
            for label, rs in groups.items()}


# ------------------------------------------------------------------ Fig. 8: generalisation to unseen rooms

def _gen():
    from .generalisation import train as gen  # imported here: the features need their backbone packages only then

    return gen


FIG8_ROOM_COUNTS = (4, 8, 12, 16)  # Sec. V-D
FIG8_METHODS = ("gen-a3c", "gen-a3c+invdm", "gen-a3c+loop", "gen-a3c+mapper", "gen-a3c+loop+mapper")  # Fig. 8
FIG8_LABELS = dict(zip(FIG8_METHODS, ("A3C", "A3C+InvDM", "A3C+Loop", "A3C+Mapper", "A3C+Loop+Mapper")))  # as Fig. 8 names them
FIG8_BUDGET_HOURS = 10.0  # the generalisation grid's compute aim on this machine (training, one run at a time)
# Training frames per run by learning (results/pilot-fig8-learning/, mgvn.generalisation.frames_rule): F(k), the
# frames at which a pilot of A3C+Loop+Mapper (MgCl, FIG8_ENVS environments, a seed outside the grid's) has levelled
# off and reached 0.4 of the oracle in its k training rooms. A number of rooms whose pilot has not run, or gave no
# F (16: its pilot never reached 0.3 of the oracle and collapsed, results/pilot-fig8-learning/README.md), has none.
FIG8_FRAMES = {4: 800_000, 8: 1_750_000, 12: 3_150_000}
# DEVIATION (Sec. V-D names A3C and the auxiliary modules only): the grid's models relabel (MgCl), without which
# they stayed at the random walk's level in their own training rooms (results/fig8/README.md); the paper's plain
# models run beside them in the 4-room cell (book: How we read the paper, read-fig8-mgcl).
FIG8_MGCL = True
# The learner's environments per update: 64, about twice the frames per second of 16 (benchmarks/results/
# gen-learner*.json), learning less per frame, for which its own pilot's F(k) accounts (book: How we read the
# paper, read-fig8-envs).
FIG8_ENVS = 64
# The grid before these (results/fig8-500k/), 16 environments without MgCl: 500,000 frames for every number of
# rooms, sized by a compute budget (size_fig8_frames on the first cell's speeds, results/fig8-750k/). Its
# models did not learn their training rooms.
FIG8_BUDGET_FRAMES = {k: 500_000 for k in FIG8_ROOM_COUNTS}
FIG8_FRAMES_ARE_PLACEHOLDERS = False
FIG8_POLICY = "sampling"  # the policy whose held-out success the claims read (the greedy one is stored beside it)


def fig8_model(result: Mapping) -> str:
    """A Fig. 8 result's model as tables and figures name it: its method, with ``+mgcl`` where it relabels
    (``GeneralisationConfig.mgcl``)."""
    cfg = result["config"]
    return cfg["method"] + ("+mgcl" if cfg.get("mgcl") else "")


FIG8_PILOT_METHOD = "gen-a3c+loop+mapper"  # the model whose pilot sets F(k) (the paper's best, Sec. V-D)


def fig8_pilots(folder: str | Path | None = None) -> dict[int, dict]:
    """``rooms -> result`` of the stored pilots that set :data:`FIG8_FRAMES`: :data:`FIG8_PILOT_METHOD`
    with the grid's learner (:data:`FIG8_MGCL`, :data:`FIG8_ENVS`, the default learning rate).

    ``folder``: default ``results/pilot-fig8-learning``. Two pilots of one number of rooms raise a
    ``ValueError`` (which of them sets ``F(k)`` would be ambiguous).
    """
    from .generalisation.train import GeneralisationConfig

    folder = Path(folder) if folder is not None else RESULTS_DIR / "pilot-fig8-learning"
    lr = GeneralisationConfig().lr
    out: dict[int, dict] = {}
    for path in sorted(folder.glob(f"*/rooms*_{FIG8_PILOT_METHOD}_mgcl_seed*.json")):
        r = read_result(path)
        c = r["config"]
        if c["method"] == FIG8_PILOT_METHOD and c["envs"] == FIG8_ENVS and bool(c["mgcl"]) == FIG8_MGCL \
                and c["lr"] == lr:
            if int(c["rooms"]) in out:
                raise ValueError(f"two pilots of {c['rooms']} rooms in {folder}: {path.parent.name} and "
                                 f"{out[int(c['rooms'])]['pilot_dir']}")
            out[int(c["rooms"])] = {**r, "pilot_dir": path.parent.name}
    return out


def fig8_grid_hours(frames: int, ms_per_frame: float, seeds: int = 3) -> float:
    """Training hours of the Fig. 8 grid at ``frames`` per run, one run at a time.

    ``ms_per_frame``: the five models' milliseconds per frame summed (:func:`size_fig8_frames`).
    """
    return seeds * len(FIG8_ROOM_COUNTS) * frames * ms_per_frame / 1000.0 / 3600.0


def size_fig8_frames(runs: Sequence[dict], budget_hours: float = FIG8_BUDGET_HOURS, seeds: int = 3,
                     step: int = 250_000, tolerance: float = 0.05) -> dict:
    """The budget rule that sized the 500,000-frame grid (``results/fig8-500k/``) from measured speeds.

    Its models did not learn their training rooms; today's grid trains :data:`FIG8_FRAMES`, set by learning.

    ``runs``: stored Fig. 8 runs, at least one of each model of :data:`FIG8_METHODS`; a model's
    speed is its runs' frames over their training wall time (``train_wall_time_s``, the held-out
    tests left out). Every number of rooms trains the same ``F`` frames (Sec. V-D), so the grid
    (:data:`FIG8_METHODS` x :data:`FIG8_ROOM_COUNTS` x ``seeds``, one run at a time) costs
    ``seeds * len(FIG8_ROOM_COUNTS) * F * ms_per_frame``, ``ms_per_frame`` being the five models'
    milliseconds per frame summed. ``F`` is the largest multiple of ``step`` whose cost fits in
    about ``budget_hours``: at most ``(1 + tolerance) * budget_hours`` (the pilot's 750,000 was
    accepted at 10.3 of 10 hours).

    Returns ``fps`` (model -> frames per second), ``ms_per_frame``, ``frames`` (number of rooms ->
    ``F``) and ``hours`` (the grid's estimated training time at ``F``).
    """
    frames_s: dict[str, float] = {}
    wall_s: dict[str, float] = {}
    for r in runs:
        m = r["config"].get("method")
        if m in FIG8_METHODS and r.get("train_wall_time_s"):
            frames_s[m] = frames_s.get(m, 0.0) + float(r["frames"])
            wall_s[m] = wall_s.get(m, 0.0) + float(r["train_wall_time_s"])
    missing = [m for m in FIG8_METHODS if m not in frames_s]
    if missing:
        raise ValueError(f"the speeds need a stored run of every Fig. 8 model; none of {', '.join(missing)}")
    fps = {m: frames_s[m] / wall_s[m] for m in FIG8_METHODS}
    ms_per_frame = sum(1000.0 / v for v in fps.values())
    f = int((1 + tolerance) * budget_hours / fig8_grid_hours(1, ms_per_frame, seeds)) // step * step
    if f < step:
        raise ValueError(f"not even {step:,} frames per run fit in {budget_hours} hours "
                         f"({fig8_grid_hours(step, ms_per_frame, seeds):.1f} hours at {ms_per_frame:.2f} ms per frame)")
    return {"fps": fps, "ms_per_frame": ms_per_frame, "frames": {k: f for k in FIG8_ROOM_COUNTS},
            "hours": fig8_grid_hours(f, ms_per_frame, seeds)}


def fig8_grid(frames: dict[int, int] | None = None, seeds: Iterable[int] = (0, 1, 2),
              room_counts: Sequence[int] | None = None, methods: Sequence[str] = FIG8_METHODS, **overrides) -> list:
    """The configurations of Fig. 8 (Sec. V-D): every model of ``methods`` on each number of training rooms.

    ``frames`` maps a number of rooms to training frames per run (default :data:`FIG8_FRAMES`);
    ``room_counts`` defaults to the numbers of rooms ``frames`` gives; ``overrides`` set any other
    :class:`~mgvn.generalisation.train.GeneralisationConfig` field (default ``envs`` :data:`FIG8_ENVS`
    and ``mgcl`` :data:`FIG8_MGCL`). Seeds are outermost, so a grid cut short still has every cell for its
    first seeds.
    """
    gen = _gen()
    frames = dict(FIG8_FRAMES if frames is None else frames)
    room_counts = sorted(frames) if room_counts is None else room_counts
    overrides = {"envs": FIG8_ENVS, "mgcl": FIG8_MGCL, **overrides}
    unknown = [m for m in methods if m not in gen.METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown} (choose from {', '.join(gen.METHODS)})")
    missing = sorted(set(room_counts) - set(frames))
    if missing:
        raise ValueError(f"frames gives no training frames for {missing} room(s) (it gives {sorted(frames)})")
    out = []
    for seed in seeds:
        for k in room_counts:
            for m in methods:
                out.append(gen.GeneralisationConfig(method=m, rooms=int(k), seed=seed, total_frames=int(frames[k]),
                                                    **overrides).validate())
    return out


def fig8_cells(results: Sequence[dict], policy: str = FIG8_POLICY) -> dict:
    """``(rooms, model) -> {"success": (mean, std, n), "random": mean, "oracle": mean}`` over seeds (held-out rooms)."""
    groups: dict = {}
    for r in results:
        ev = r.get("held_out_eval")
        if not ev:
            continue
        groups.setdefault((int(r["config"]["rooms"]), fig8_model(r)), []).append(ev)
    out = {}
    for key, evs in groups.items():
        s = [e[policy]["success_rate"] for e in evs]
        out[key] = {"success": (float(np.mean(s)), _std(s), len(s)),
                    "random": float(np.mean([e["random"]["success_rate"] for e in evs])),
                    "oracle": float(np.mean([e["oracle"]["success_rate"] for e in evs]))}
    return out


def fig8_training_scores(results: Sequence[dict], policy: str = FIG8_POLICY) -> dict:
    """``(rooms, model) -> (mean, std, n)`` over seeds of the score in the run's own training rooms, as a
    fraction of the oracle's (episodes per 2000 frames, ``final_eval``), and ``"random"`` likewise: what
    :mod:`mgvn.claims` reads to decide whether a Fig. 8 model learned the task it trained on."""
    groups: dict = {}
    for r in results:
        if not r.get("held_out_eval"):
            continue
        ev, key = r["final_eval"], (int(r["config"]["rooms"]), fig8_model(r))
        oracle = max(float(ev["oracle"]["episodes_per_2000_frames"]), 1e-9)
        groups.setdefault(key, []).append(float(ev[policy]["episodes_per_2000_frames"]) / oracle)
        groups.setdefault((key[0], "random"), []).append(float(ev["random"]["episodes_per_2000_frames"]) / oracle)
    return {k: (float(np.mean(v)), _std(v), len(v)) for k, v in groups.items()}
