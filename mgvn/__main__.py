"""Command line: ``python -m mgvn {train,evaluate,fig6,fig7,fig8,claims,diagnose,scene,classroom,budget} ...`` (``--help`` on each).

Every argument is checked before any work starts. An error is one line on
stderr, ``mgvn: error: ...``, with exit status 2; ``--debug`` shows the
traceback instead. Sizes whose memory estimate (:mod:`mgvn.resources`) exceeds
the machine's are refused, and so are more than
``mgvn.resources.MAX_WORKERS_PER_CORE`` learner processes per core (more
processes than cores only warn); ``fig6``/``fig7 --executor ray`` leave that to Ray,
whose nodes are not this machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

EXIT_USAGE = 2


class UsageError(Exception):
    """A bad command line: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are :class:`UsageError` (one line, no usage block)."""

    def error(self, message):
        raise UsageError(message)


# ------------------------------------------------------------------ argument types

def _integer(text: str, low: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {v}")
    return v


def positive_int(text: str) -> int:
    return _integer(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    return _integer(text, 0, "an integer >= 0")


def _number(text: str, positive: bool) -> float:
    what = "a positive number" if positive else "a number >= 0"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
    return v


def positive_float(text: str) -> float:
    return _number(text, True)


def non_negative_float(text: str) -> float:
    return _number(text, False)


def _json_or_none(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return None


def _is_positive_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def frames_per_scene(text: str) -> int | dict[str, int]:
    """``--frames`` of fig6: one positive integer for every scene, or a JSON object scene -> positive integer."""
    from .scenes.spec import CATEGORIES

    v = _json_or_none(text)
    if _is_positive_int(v):
        return v
    if isinstance(v, dict) and v:
        unknown = [k for k in v if k not in CATEGORIES]
        if unknown:
            raise argparse.ArgumentTypeError(f"unknown scene(s) {unknown} in {text}; "
                                             f"scenes are {', '.join(CATEGORIES)}")
        bad = {k: n for k, n in v.items() if not _is_positive_int(n)}
        if not bad:
            return v
        raise argparse.ArgumentTypeError(f"frames must be positive integers, got {json.dumps(bad)}")
    raise argparse.ArgumentTypeError(f"expected a positive integer or a JSON object of scene -> positive integer "
                                     f"(e.g. '{{\"Bathroom\": 200000}}'), got {text!r}")


def frames_per_scene_count(text: str) -> int | dict[int, int]:
    """``--frames`` of fig7: one positive integer for every run, or a JSON object number of scenes -> positive integer."""
    v = _json_or_none(text)
    if _is_positive_int(v):
        return v
    if isinstance(v, dict) and v:
        out = {}
        for k, n in v.items():
            if not k.isdigit() or not 1 <= int(k) <= 4:
                raise argparse.ArgumentTypeError(f"keys are numbers of scenes 1..4, got {k!r} in {text}")
            if not _is_positive_int(n):
                raise argparse.ArgumentTypeError(f"frames must be positive integers, got {json.dumps({k: n})}")
            out[int(k)] = n
        return out
    raise argparse.ArgumentTypeError(f"expected a positive integer or a JSON object of number of scenes -> positive "
                                     f"integer (e.g. '{{\"1\": 300000, \"4\": 2400000}}'), got {text!r}")


# ------------------------------------------------------------------ the parser

def _add_config_args(p: argparse.ArgumentParser) -> None:
    from .a3c import INVDM_UPDATES, TRAINER_METHODS, A3CConfig
    from .nets import MultigoalNet
    from .scenes.spec import CATEGORIES

    d = A3CConfig()
    p.add_argument("--scene", default=d.scene, choices=list(CATEGORIES))
    p.add_argument("--scenes", nargs="+", default=None, choices=list(CATEGORIES),
                   help="several scenes for one agent (Sec. V-C), --num-goals goals each; replaces --scene")
    p.add_argument("--multibranch", action="store_true",
                   help="with --scenes: one set of fully connected layers per scene (Sec. V-C)")
    p.add_argument("--scene-seed", type=non_negative_int, default=d.scene_seed)
    p.add_argument("--num-goals", type=positive_int, default=d.num_goals)
    p.add_argument("--method", default=d.method, choices=list(TRAINER_METHODS),
                   help="a3c, invdm, mgcl, invdm+mgcl (Fig. 6), or icm (A3C with the curiosity module, a Fig. 7 baseline)")
    p.add_argument("--frames", type=positive_int, default=d.total_frames, help="total training frames")
    p.add_argument("--workers", type=positive_int, default=d.num_workers, help="1 = synchronous, reproducible")
    p.add_argument("--envs-per-worker", type=positive_int, default=d.envs_per_worker)
    p.add_argument("--lr", type=positive_float, default=d.lr)
    p.add_argument("--rmsprop-eps", type=positive_float, default=d.rmsprop_eps)
    p.add_argument("--seed", type=non_negative_int, default=d.seed)
    p.add_argument("--checkpoint-every", type=positive_int, default=d.checkpoint_every,
                   help="frames between checkpoints")
    p.add_argument("--invdm-coef", type=non_negative_float, default=d.invdm_coef,
                   help="weight of the InvDM (Eq. 5)")
    p.add_argument("--invdm-update", default=d.invdm_update, choices=list(INVDM_UPDATES),
                   help="separate: each loss clipped and normalised on its own; joint: one summed loss")
    p.add_argument("--init", default=d.init, choices=list(MultigoalNet.INITS), help="network initialisation")
    p.add_argument("--global-clip", action="store_true", help="clip the whole gradient at once, not per part")
    p.add_argument("--threads", type=non_negative_int, default=d.threads_per_worker,
                   help="torch threads per worker (0: cores / workers)")


def _config(a) -> "A3CConfig":
    from .a3c import A3CConfig

    return A3CConfig(scene=a.scene, scenes=tuple(a.scenes) if a.scenes else None, multibranch=a.multibranch,
                     scene_seed=a.scene_seed, num_goals=a.num_goals, method=a.method,
                     total_frames=a.frames, num_workers=a.workers, envs_per_worker=a.envs_per_worker, lr=a.lr,
                     rmsprop_eps=a.rmsprop_eps, seed=a.seed, checkpoint_every=a.checkpoint_every,
                     invdm_coef=a.invdm_coef, invdm_update=a.invdm_update, init=a.init, clip_per_part=not a.global_clip,
                     threads_per_worker=a.threads)


def _add_eval_args(p: argparse.ArgumentParser, frames_flag: str) -> None:
    p.add_argument(frames_flag, type=positive_int, default=20_000, help="frames of the paper's metric")
    p.add_argument(frames_flag.replace("frames", "episodes-per-goal"), type=positive_int, default=20,
                   help="fixed-start episodes per goal for the success rate and SPL")


def build_parser() -> argparse.ArgumentParser:
    from .a3c import METHODS, A3CConfig
    from .experiments import FIG6_SCENES

    debug = argparse.ArgumentParser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an error instead of one line")
    ap = _Parser(prog="python -m mgvn", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error instead of one line")
    sub = ap.add_subparsers(dest="cmd", required=True,
                            metavar="{train,evaluate,fig6,fig7,fig8,claims,diagnose,scene,classroom,budget}")
    t = sub.add_parser("train", parents=[debug], help="train one agent and write its result file (resumable)")
    _add_config_args(t)
    t.add_argument("--out", default="runs", help="directory for the result JSON and the checkpoint")
    _add_eval_args(t, "--eval-frames")
    e = sub.add_parser("evaluate", parents=[debug], help="evaluate a checkpoint: paper metric, success rate, SPL")
    e.add_argument("checkpoint")
    e.add_argument("--scene-file", default=None, metavar="DUMP.h5",
                   help="the AI2-THOR dump the checkpoint was trained on (mgvn.scenes.load_ai2thor_dump)")
    _add_eval_args(e, "--frames")
    g = sub.add_parser("fig6", parents=[debug], help="run (or continue) the Fig. 6 grid")
    g.add_argument("--out", default="results/fig6")
    g.add_argument("--frames", type=frames_per_scene, default=None,
                   help='training frames: one number for every scene, or JSON per scene, e.g. \'{"Bathroom": 200000}\' '
                        "(default: mgvn.experiments.FIG6_FRAMES)")
    g.add_argument("--scenes", nargs="*", default=None, choices=list(FIG6_SCENES))
    g.add_argument("--goals", nargs="*", type=positive_int, default=None, help="goal counts (default 2 4)")
    g.add_argument("--methods", nargs="*", default=None, choices=list(METHODS))
    _add_grid_run_args(g)
    _add_fig7_parser(sub, debug)
    _add_fig8_parser(sub, debug)
    h = sub.add_parser("diagnose", parents=[debug],
                       help="train one agent and trace its features' health (one JSON file)")
    _add_config_args(h)
    h.add_argument("--every", type=positive_int, default=8000, help="frames between rows of the trace")
    h.add_argument("--out", default=None, help="folder of the trace (default results/diagnostics, "
                                                "results/diagnostics/gradients with --gradients)")
    h.add_argument("--gradients", action="store_true",
                   help="trace A3C's and the InvDM's gradients in the shared layers instead (one synchronous learner)")
    h.add_argument("--name", default=None, help="file name without .json (default: from the configuration)")
    s = sub.add_parser("scene", parents=[debug], help="build (and cache) a scene and print its summary")
    from .scenes.spec import CATEGORIES

    s.add_argument("category", choices=list(CATEGORIES))
    s.add_argument("--seed", type=non_negative_int, default=0)
    _add_classroom_parser(sub, debug)
    from .budget import BUDGETS

    b = sub.add_parser("budget", parents=[debug],
                       help="show the chapters' budget, or save one for every later session (JupyterLab's kernels too)")
    b.add_argument("name", nargs="?", choices=list(BUDGETS), help="the budget to save (omit to show the current one)")
    b.add_argument("--unset", action="store_true", help="remove the saved budget (back to the default)")
    return ap


def _add_grid_common_args(g: argparse.ArgumentParser, threads_help: str) -> None:
    """The options of every grid: seeds, where the runs go, checkpoints, threads."""
    g.add_argument("--seeds", type=positive_int, default=3, help="how many seeds of every cell")
    g.add_argument("--first-seed", type=non_negative_int, default=0,
                   help="the seeds are FIRST_SEED .. FIRST_SEED+SEEDS-1 (default 0)")
    g.add_argument("--parallel", type=positive_int, default=1, help="runs at once")
    g.add_argument("--executor", default="local", choices=["local", "ray"], help="where the runs go")
    g.add_argument("--ray-address", default=None, metavar="ADDR", help="the Ray cluster (with --executor ray)")
    g.add_argument("--checkpoint-every", type=positive_int, default=50_000,
                   help="frames between checkpoints of every run")
    g.add_argument("--threads", type=non_negative_int, default=0, help=threads_help)


def _add_grid_run_args(g: argparse.ArgumentParser) -> None:
    """The options of the A3C grids (fig6, fig7): the common ones, learner sizes, the InvDM, evaluation."""
    _add_grid_common_args(g, "torch threads per worker of every run (0: the cores given to the run / workers); "
                             "speed only, not part of a run's identity")
    g.add_argument("--workers", type=positive_int, default=2)
    g.add_argument("--envs-per-worker", type=positive_int, default=8)
    g.add_argument("--invdm-coef", type=non_negative_float, default=None,
                   help="weight of the InvDM (Eq. 5) for every run (default: A3CConfig's); "
                        "a grid with another weight needs its own --out, since runs are skipped by name")
    g.add_argument("--invdm-update", default=None, choices=["separate", "joint"],
                   help="how the InvDM's gradient is combined with A3C's (default: A3CConfig's, separate)")
    _add_eval_args(g, "--eval-frames")


def _add_fig7_parser(sub, debug: argparse.ArgumentParser) -> None:
    from .experiments import (FIG7_BASELINE_FRAMES, FIG7_FRAMES, FIG7_GOALS, FIG7_METHOD, FIG7_METHODS, FIG7_MODELS,
                              FIG7_SCALING)

    g = sub.add_parser("fig7", parents=[debug],
                       help="run (or continue) the Fig. 7 grid: one agent in several scenes, single- and multibranch")
    g.add_argument("--out", default="results/fig7")
    g.add_argument("--frames", type=frames_per_scene_count, default=None,
                   help='training frames per run: one number, or JSON per number of scenes, e.g. \'{"1": 300000, '
                        '"4": 2400000}\' (default: mgvn.experiments.FIG7_FRAMES, sized by the pilot in '
                        f'results/pilot-fig7: {", ".join(f"{k} scene(s) {n:,}" for k, n in FIG7_FRAMES.items())}; '
                        "four-scene dqn and dqn+her runs: FIG7_BASELINE_FRAMES, "
                        f'{", ".join(f"{m} {n:,}" for m, n in FIG7_BASELINE_FRAMES.items())}, sized to fit 10 hours)')
    g.add_argument("--goals", nargs="*", type=positive_int, default=None,
                   help=f"goals per scene of the all-scenes part (default {' '.join(map(str, FIG7_GOALS))}); "
                        "none (--goals with nothing after it) leaves that part out")
    g.add_argument("--scaling", nargs="*", type=positive_int, default=None,
                   help=f"numbers of scenes of the scaling study, 4 goals each (default "
                        f"{' '.join(map(str, FIG7_SCALING))}); none leaves the study out")
    g.add_argument("--models", nargs="*", default=None, choices=list(FIG7_MODELS))
    g.add_argument("--methods", nargs="+", default=None, choices=list(FIG7_METHODS),
                   help=f"methods of the grid (default {FIG7_METHOD}); icm, dqn, dqn+her and tdvn are one run per cell "
                        "(listed with the single-branch model; tdvn has its own scene-specific layers)")
    _add_grid_run_args(g)


def frames_per_room_count(text: str) -> int | dict[int, int]:
    """``--frames`` of fig8: one positive integer for every run, or a JSON object number of rooms -> positive integer."""
    v = _json_or_none(text)
    if _is_positive_int(v):
        return v
    if isinstance(v, dict) and v and all(k.isdigit() and int(k) > 0 and _is_positive_int(n) for k, n in v.items()):
        return {int(k): n for k, n in v.items()}
    raise argparse.ArgumentTypeError(f"expected a positive integer or a JSON object of number of rooms -> positive "
                                     f"integer (e.g. '{{\"4\": 200000, \"16\": 800000}}'), got {text!r}")


def _add_fig8_parser(sub, debug: argparse.ArgumentParser) -> None:
    from .experiments import FIG8_ENVS, FIG8_FRAMES, FIG8_METHODS, FIG8_ROOM_COUNTS

    g = sub.add_parser("fig8", parents=[debug],
                       help="run (or continue) the Fig. 8 grid: the generalisation models, tested in unseen rooms")
    g.add_argument("--out", default="results/fig8")
    g.add_argument("--frames", type=frames_per_room_count, default=None,
                   help='training frames per run: one number, or JSON per number of rooms, e.g. \'{"4": 200000}\' '
                        "(default: mgvn.experiments.FIG8_FRAMES, each number of rooms' F(k) from its learning pilot, "
                        "results/pilot-fig8-learning)")
    g.add_argument("--rooms", nargs="+", type=positive_int, default=None,
                   help=f"numbers of training rooms, of {' '.join(map(str, FIG8_ROOM_COUNTS))} in the paper (default: "
                        f"those with a default F(k), {' '.join(map(str, sorted(FIG8_FRAMES)))})")
    g.add_argument("--methods", nargs="+", default=None, choices=list(FIG8_METHODS))
    g.add_argument("--envs", type=positive_int, default=FIG8_ENVS,
                   help=f"environments of each run, at least its rooms (default {FIG8_ENVS})")
    g.add_argument("--mgcl", action=argparse.BooleanOptionalAction, default=True,
                   help="train every model with multigoal co-learning (GeneralisationConfig.mgcl; a deviation from "
                        "Fig. 8's models, results/fig8/README.md); --no-mgcl: the paper's plain models (default: --mgcl)")
    _add_grid_common_args(g, "torch threads of every run (0: all cores); speed only, not part of a run's identity")
    _add_eval_args(g, "--eval-frames")


def _add_classroom_parser(sub, debug: argparse.ArgumentParser) -> None:
    from .budget import BUDGETS

    j = sub.add_parser("claims", parents=[debug],
                       help="the paper's claims C1-C8 judged from stored results: intervals over seeds and verdicts")
    j.add_argument("--results", default=None, metavar="DIR",
                   help="the folder holding fig6/, fig7/ and fig8/ (default: the committed results/)")
    j.add_argument("--metric", choices=("mean", "final"), default="mean",
                   help="Fig. 6 and 7 score: the whole run (mean, default) or its last tenth (final)")
    j.add_argument("--cells", action="store_true", help="one row per cell as well as per claim")
    j.add_argument("--costs", action="store_true",
                   help="the inconclusive cells, cheapest to decide first: seeds, runs and hours that would decide each")
    j.add_argument("--json", action="store_true", help="every record as JSON")
    x = sub.add_parser("export-agent", parents=[debug],
                       help="a finished run's network as a small agent file the chapters load (mgvn.agents)")
    x.add_argument("result", metavar="RESULT.json", help="the run's result file")
    x.add_argument("checkpoint", metavar="CHECKPOINT.pt", help="its final checkpoint (<out>/checkpoints/<run>.final.pt)")
    x.add_argument("out", metavar="AGENT.pt", help="the agent file to write (the committed ones: results/agents/)")
    c = sub.add_parser("classroom", parents=[debug], help="student notebooks of the chapters; grading of submissions")
    csub = c.add_subparsers(dest="classroom_cmd", required=True, metavar="{release,grade}")
    r = csub.add_parser("release", parents=[debug],
                        help="write the chapters as student notebooks (.ipynb), each solution a stub")
    r.add_argument("out", metavar="OUT", help="folder for the notebooks")
    r.add_argument("--chapters", nargs="+", default=None, metavar="CHAPTER",
                   help="chapter files, .md or .ipynb (default: every chapter in book/chapters)")
    r.add_argument("--instructor", action="store_true",
                   help="the instructor's edition: solutions kept, nbgrader's metadata added")
    g = csub.add_parser("grade", parents=[debug],
                        help="execute submitted notebooks and report each exercise's check per student")
    g.add_argument("submissions", metavar="SUBMISSIONS",
                   help="a folder with one subfolder of notebooks per student (or notebooks named by student)")
    g.add_argument("--csv", default=None, help="the verdicts, one row per check (default: SUBMISSIONS/grades.csv)")
    g.add_argument("--markdown", default=None, help="the table, one row per student (default: SUBMISSIONS/grades.md)")
    g.add_argument("--timeout", type=positive_int, default=600, help="seconds a cell may run")
    g.add_argument("--budget", default="smoke", choices=list(BUDGETS), help="MGVN_BUDGET of the notebooks' kernels")


# ------------------------------------------------------------------ checks before work

def _warn(message: str) -> None:
    print(f"mgvn: warning: {message}", file=sys.stderr)


def _check_out_dir(flag: str, path: str) -> None:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {path} exists and is not a directory")


def _check_training(cfg, parallel: int = 1, num_states: int | None = None) -> None:
    from .resources import check_training

    for w in check_training(cfg, parallel, num_states):
        _warn(w)


def _check_evaluation(frames: int, episodes_per_goal: int, num_goals: int, num_states: int | None = None) -> None:
    from .resources import _DEFAULT_STATES, check_memory, evaluation_bytes

    check_memory(evaluation_bytes(frames, episodes_per_goal * num_goals, num_states or _DEFAULT_STATES),
                 f"an evaluation of {frames} frames and {episodes_per_goal} episodes per goal",
                 "use fewer evaluation frames or episodes per goal")


def _grid_frames(frames, scenes) -> dict[str, int]:
    from .experiments import FIG6_FRAMES

    if frames is None:
        return dict(FIG6_FRAMES)
    if isinstance(frames, int):
        return {s: frames for s in scenes}
    missing = [s for s in scenes if s not in frames]
    if missing:
        raise UsageError(f"--frames gives no frames for scene(s) {', '.join(missing)} (it gives {', '.join(frames)}); "
                         "give every scene of --scenes, or one number for all")
    return frames


def _make_executor(a):
    if a.ray_address is not None and a.executor != "ray":
        raise UsageError("--ray-address is only for --executor ray")
    from .runner import make_executor

    return make_executor(a.executor, parallel=a.parallel, ray_address=a.ray_address)


def _checkpoint_scene(cfg, ckpt: str, scene_file: str | None):
    """The scene a checkpoint's network is evaluated on: its generated room, or ``scene_file``."""
    from .scenes import load_ai2thor_dump
    from .scenes.graph import load_scene
    from .scenes.spec import CATEGORIES

    if scene_file is not None:
        scene = load_ai2thor_dump(scene_file)
        if scene.name != cfg.scene:
            _warn(f"{ckpt} was trained on scene {cfg.scene!r}; evaluating it on {scene.name!r} from {scene_file}")
        return scene
    if cfg.scene not in CATEGORIES:
        raise UsageError(f"{ckpt} was trained on scene {cfg.scene!r}, not one of the generated categories "
                         f"({', '.join(CATEGORIES)}); give its AI2-THOR dump with --scene-file DUMP.h5")
    return load_scene(cfg.scene, cfg.scene_seed)


# ------------------------------------------------------------------ commands

def _run(a) -> int:
    if a.cmd == "train":
        from .experiments import run_one

        cfg = _config(a)
        cfg.validate()
        _check_out_dir("--out", a.out)
        _check_training(cfg)
        _check_evaluation(a.eval_frames, a.eval_episodes_per_goal, cfg.num_goals)
        path = run_one(cfg, a.out, eval_frames=a.eval_frames, eval_episodes_per_goal=a.eval_episodes_per_goal,
                       progress=True)
        r = json.loads(Path(path).read_text())
        print(f"wrote {path}")
        print(json.dumps(r["final_eval"], indent=1))
    elif a.cmd == "evaluate":
        from .envs import resolve_goals
        from .evaluation import read_checkpoint
        from .experiments import _finite, evaluate_policy
        from .runner import learner_of

        if a.scene_file is not None and not Path(a.scene_file).is_file():
            raise UsageError(f"--scene-file {a.scene_file}: no such file")
        d = read_checkpoint(a.checkpoint)
        spec = learner_of({"config": d["config"]})  # the learner whose method the checkpoint names (A3C if none)
        fields = {f.name for f in dataclasses.fields(spec.config_type)}
        raw = {k: v for k, v in d["config"].items() if k in fields}
        raw["goals"] = tuple(raw["goals"]) if raw.get("goals") else None
        try:
            cfg = spec.config_type(**raw)
            net = spec.network(cfg)
            net.load_state_dict(d["model"])
        except (TypeError, ValueError, RuntimeError) as e:
            raise UsageError(f"{a.checkpoint}: not a checkpoint of this mgvn's network "
                             f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from e
        if cfg.scenes is not None:  # several scenes: each, and over all of them
            from .experiments import evaluate_scenes
            from .scenes.graph import load_scene

            if a.scene_file is not None:
                raise UsageError(f"{a.checkpoint} was trained on {len(cfg.scenes)} scenes; --scene-file is for one")
            scenes = [load_scene(name, cfg.scene_seed) for name in cfg.scenes]
            goals = [resolve_goals(sc, None, cfg.num_goals, cfg.goal_seed) for sc in scenes]
            _check_evaluation(a.frames, a.episodes_per_goal, cfg.num_goals, max(sc.num_states for sc in scenes))
            overall, per_scene = evaluate_scenes(net, scenes, goals, a.frames, a.episodes_per_goal, policy=spec.policy)
            print(json.dumps(_finite({"overall": overall, "per_scene": per_scene}), indent=1))
            return 0
        scene = _checkpoint_scene(cfg, a.checkpoint, a.scene_file)
        goals = resolve_goals(scene, cfg.goals, cfg.num_goals, cfg.goal_seed)
        _check_evaluation(a.frames, a.episodes_per_goal, len(goals), scene.num_states)
        print(json.dumps(_finite(evaluate_policy(net, scene, goals, a.frames, a.episodes_per_goal, policy=spec.policy)),
                         indent=1))
    elif a.cmd == "fig6":
        from .experiments import FIG6_GOALS, FIG6_SCENES, fig6_grid, run_grid
        from .scenes.graph import load_scene

        scenes = a.scenes or list(FIG6_SCENES)
        kw = {"scenes": scenes, "checkpoint_every": a.checkpoint_every, "threads_per_worker": a.threads}
        if a.invdm_coef is not None:
            kw["invdm_coef"] = a.invdm_coef
        if a.invdm_update is not None:
            kw["invdm_update"] = a.invdm_update
        if a.goals:
            kw["goal_counts"] = a.goals
        if a.methods:
            kw["methods"] = a.methods
        _check_out_dir("--out", a.out)
        cfgs = fig6_grid(_grid_frames(a.frames, scenes), seeds=range(a.first_seed, a.first_seed + a.seeds), num_workers=a.workers,
                         envs_per_worker=a.envs_per_worker, **kw)
        for s in scenes:  # every goal count must fit the room, before the first run trains
            cands = len(load_scene(s, 0).goal_candidates)
            too_many = sorted({k for k in (a.goals or FIG6_GOALS) if k > cands})
            if too_many:
                raise UsageError(f"--goals {' '.join(map(str, too_many))}: {s} has only {cands} goal candidates")
        if a.executor == "local":  # a Ray cluster's nodes are not this machine
            biggest = max(cfgs, key=lambda c: (c.total_frames, c.num_goals))
            _check_training(biggest, parallel=min(a.parallel, len(cfgs)))
            _check_evaluation(a.eval_frames, a.eval_episodes_per_goal, max(a.goals or FIG6_GOALS))
        executor = _make_executor(a)
        paths = run_grid(cfgs, a.out, executor, eval_frames=a.eval_frames,
                         eval_episodes_per_goal=a.eval_episodes_per_goal)
        print(f"{len(paths)} results in {a.out}")
    elif a.cmd == "fig7":
        _run_fig7(a)
    elif a.cmd == "fig8":
        _run_fig8(a)
    elif a.cmd == "claims":
        _run_claims(a)
    elif a.cmd == "export-agent":
        from .agents import export_agent, load_agent

        path = export_agent(a.result, a.checkpoint, a.out)
        agent = load_agent(path)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): {agent.result_name}")
    elif a.cmd == "diagnose":
        import time

        from .diagnostics import trace_gradients, trace_training
        from .experiments import _write_json_atomic, provenance, run_name

        cfg = _config(a)
        cfg.validate()
        if a.gradients and cfg.num_workers != 1:
            raise UsageError(f"--gradients traces one synchronous learner: use --workers 1 (got {cfg.num_workers})")
        out = a.out or ("results/diagnostics/gradients" if a.gradients else "results/diagnostics")
        _check_out_dir("--out", out)
        _check_training(cfg)
        if a.gradients:
            default = run_name(cfg) + (f"_{cfg.invdm_update}_invdm{cfg.invdm_coef:g}" if cfg.use_invdm else "")
        else:
            default = (f"{run_name(cfg)}_{cfg.init}-init_" + ("per-part" if cfg.clip_per_part else "global") +
                       "-clip" + (f"_invdm{cfg.invdm_coef:g}" if cfg.use_invdm else ""))
        name = a.name or default
        if not name or os.sep in name or name in (".", ".."):
            raise UsageError(f"--name must be a file name without a directory, got {name!r}")
        t0 = time.time()
        rows = (trace_gradients if a.gradients else trace_training)(cfg, a.every, progress=True)
        path = Path(out) / f"{name}.json"
        _write_json_atomic(path, {"name": name, "config": dataclasses.asdict(cfg), "every_frames": a.every,
                                  "trace": rows, "wall_time_s": time.time() - t0, "provenance": provenance()})
        print(f"trace of {len(rows)} rows in {path}")
    elif a.cmd == "classroom":
        from . import classroom

        if a.classroom_cmd == "release":
            _check_out_dir("OUT", a.out)
            paths = classroom.release(a.out, a.chapters, instructor=a.instructor)
            print(f"wrote {len(paths)} {'instructor' if a.instructor else 'student'} notebooks to {a.out}")
        else:
            verdicts = classroom.grade(a.submissions, timeout=a.timeout, budget=a.budget)
            csv_path = Path(a.csv or Path(a.submissions) / "grades.csv")
            md_path = Path(a.markdown or Path(a.submissions) / "grades.md")
            classroom.write_csv(verdicts, csv_path)
            table = classroom.markdown_table(verdicts)
            md_path.write_text(table)
            print(table, end="")
            print(f"wrote {csv_path} and {md_path}")
    elif a.cmd == "budget":
        from . import budget

        if a.unset and a.name:
            raise UsageError("give a budget or --unset, not both")
        if a.unset or a.name:
            print(f"{'removed' if a.unset else 'saved'} {budget.save(None if a.unset else a.name)}")
        where = budget.source()
        print(f"{budget.current().describe()} (from {'$MGVN_BUDGET' if where == 'MGVN_BUDGET' else where})")
        if a.name and where == "MGVN_BUDGET":
            _warn("$MGVN_BUDGET is set here and overrides the saved budget")
    elif a.cmd == "scene":
        from .scenes.graph import load_scene

        sc = load_scene(a.category, a.seed, progress=True)
        print(f"{sc.name}: {sc.num_states} states, {len(sc.goal_candidates)} goal candidates, "
              f"diameter {int(sc.distances.max())} actions")
    return 0


def _run_fig7(a) -> None:
    from .a3c import A3CConfig
    from .experiments import FIG7_GOALS, FIG7_METHOD, FIG7_MODELS, FIG7_SCALING, FIG7_SCENES, fig7_grid, run_grid
    from .scenes.graph import load_scene

    goal_counts = FIG7_GOALS if a.goals is None else tuple(a.goals)
    scaling = FIG7_SCALING if a.scaling is None else tuple(a.scaling)
    bad = [k for k in scaling if k > len(FIG7_SCENES)]
    if bad:
        raise UsageError(f"--scaling {' '.join(map(str, bad))}: there are only {len(FIG7_SCENES)} scenes")
    if not goal_counts and not scaling:
        raise UsageError("--goals and --scaling both empty: the grid has no runs")
    counts = sorted(({len(FIG7_SCENES)} if goal_counts else set()) | set(scaling))  # numbers of scenes of the grid
    if a.frames is None:
        frames = None  # FIG7_FRAMES, and FIG7_BASELINE_FRAMES for the baselines it cuts (fig7_grid)
    elif isinstance(a.frames, int):
        frames = {k: a.frames for k in counts}
    else:
        frames = a.frames
        missing = [k for k in counts if k not in frames]
        if missing:
            raise UsageError(f"--frames gives no frames for {', '.join(map(str, missing))} scene(s) "
                             f"(it gives {', '.join(map(str, sorted(frames)))}); give every number of scenes of the grid")
    kw = {"checkpoint_every": a.checkpoint_every, "threads_per_worker": a.threads}
    if a.invdm_coef is not None:
        kw["invdm_coef"] = a.invdm_coef
    if a.invdm_update is not None:
        kw["invdm_update"] = a.invdm_update
    _check_out_dir("--out", a.out)
    if a.workers * a.envs_per_worker < max(counts):
        raise UsageError(f"--workers {a.workers} x --envs-per-worker {a.envs_per_worker} environments cannot cover "
                         f"{max(counts)} scenes (each scene needs at least one environment)")
    cfgs = fig7_grid(frames, seeds=range(a.first_seed, a.first_seed + a.seeds), goal_counts=goal_counts,
                     scaling=scaling, models=a.models or tuple(FIG7_MODELS), num_workers=a.workers,
                     envs_per_worker=a.envs_per_worker, methods=a.methods or (FIG7_METHOD,), **kw)
    if not cfgs:
        raise UsageError("the grid has no runs (dqn and dqn+her need the single-branch model in --models)")
    used = sorted({s for c in cfgs for s in c.scenes})
    for s in used:  # every goal count must fit every room, before the first run trains
        cands = len(load_scene(s, 0).goal_candidates)
        too_many = sorted({c.num_goals for c in cfgs if s in c.scenes and c.num_goals > cands})
        if too_many:
            raise UsageError(f"--goals {' '.join(map(str, too_many))}: {s} has only {cands} goal candidates")
    if a.executor == "local":  # a Ray cluster's nodes are not this machine
        a3c_cfgs = [c for c in cfgs if isinstance(c, A3CConfig)]  # the resource model is A3C's
        if a3c_cfgs:
            biggest = max(a3c_cfgs, key=lambda c: (len(c.scenes), c.total_frames, c.num_goals))
            _check_training(biggest, parallel=min(a.parallel, len(cfgs)))
        _check_evaluation(a.eval_frames, a.eval_episodes_per_goal, max(c.num_goals for c in cfgs))
    executor = _make_executor(a)
    paths = run_grid(cfgs, a.out, executor, eval_frames=a.eval_frames, eval_episodes_per_goal=a.eval_episodes_per_goal)
    print(f"{len(paths)} results in {a.out}")


def _run_fig8(a) -> None:
    from .experiments import FIG8_FRAMES, FIG8_FRAMES_ARE_PLACEHOLDERS, FIG8_METHODS, fig8_grid, run_grid

    given = a.frames if isinstance(a.frames, dict) else FIG8_FRAMES
    counts = tuple(sorted(given) if a.rooms is None else a.rooms)
    if a.frames is None:
        frames = dict(FIG8_FRAMES)
        missing = [k for k in counts if k not in frames]
        if missing:
            raise UsageError(f"--rooms {' '.join(map(str, missing))}: no default frames (no pilot has given F(k) "
                             "for it, mgvn.experiments.FIG8_FRAMES); give --frames")
    elif isinstance(a.frames, int):
        frames = {k: a.frames for k in counts}
    else:
        frames = a.frames
        missing = [k for k in counts if k not in frames]
        if missing:
            raise UsageError(f"--frames gives no frames for {', '.join(map(str, missing))} room(s)")
    if a.envs < max(counts):
        raise UsageError(f"--envs {a.envs} cannot cover {max(counts)} rooms (each room needs an environment)")
    _check_out_dir("--out", a.out)
    cfgs = fig8_grid(frames, seeds=range(a.first_seed, a.first_seed + a.seeds), room_counts=counts,
                     methods=a.methods or FIG8_METHODS, envs=a.envs, mgcl=a.mgcl, checkpoint_every=a.checkpoint_every,
                     threads_per_worker=a.threads)
    if a.executor == "local":
        _check_evaluation(a.eval_frames, a.eval_episodes_per_goal, max(c.num_goals for c in cfgs))
    executor = _make_executor(a)
    if a.frames is None and FIG8_FRAMES_ARE_PLACEHOLDERS:
        _warn("the default --frames (mgvn.experiments.FIG8_FRAMES) are placeholders until a pilot sizes them")
    paths = run_grid(cfgs, a.out, executor, eval_frames=a.eval_frames, eval_episodes_per_goal=a.eval_episodes_per_goal)
    print(f"{len(paths)} results in {a.out}")


def _run_claims(a) -> None:
    from .claims import format_table, judge, resolution_costs, to_json

    if a.results is not None and not Path(a.results).is_dir():
        raise UsageError(f"--results {a.results}: no such folder")
    records = judge(a.results, metric=a.metric)
    if a.json:
        print(to_json(records))
        return
    if a.costs:
        rows = resolution_costs(records)
        print("| claim | cell | seeds that would decide it | more runs | hours |\n|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['claim']} | {r['cell']} | {r['seeds_to_resolve']} | {r['extra_runs']} | {r['extra_hours']:.2f} |")
        return
    print(format_table(records, level="all" if a.cells else "claim"))


def _one_line(e: BaseException) -> str:
    text = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
    text = " ".join(str(text).split())
    if isinstance(e, (UsageError, ValueError, TypeError, OSError, KeyError, IndexError)):
        return text or type(e).__name__
    return f"{type(e).__name__}: {text} (--debug shows the traceback)"


def main(argv=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    debug = False
    try:
        a = build_parser().parse_args(argv)
        debug = a.debug
        return _run(a)
    except KeyboardInterrupt:
        if debug:
            raise
        print("mgvn: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if debug:
            raise
        print(f"mgvn: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
