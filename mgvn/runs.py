"""What every learner shares: checkpoints, the training curve, the result of a run, result files, provenance.

A learner module (:mod:`mgvn.a3c`, :mod:`mgvn.baselines.dqn`) holds only its algorithm. From here it takes:

- :func:`observation_tensor`: a scene's observation table as a tensor, without a copy;
- :func:`record_episodes`: the paper's curve, episodes finished in each 2000-frame window
  (Sec. V), indexed by environment frames;
- :class:`TrainResult`: what ``train`` returns (the runner reads ``net``, ``goals``, ``curve``,
  ``frames``, ``wall_time``, ``stats``, and with several scenes ``scene_set`` and ``scene_curves``);
- :func:`save_checkpoint` / :func:`load_checkpoint`: atomic ``torch.save`` of a dict of tensors and
  plain data, read back with ``weights_only=True``; every checkpoint holds at least ``model``,
  ``config`` (the JSON of the config dataclass), ``frames``, ``curve`` and ``wall_time_s``;
- :func:`config_changes`: which fields of a config differ from the one a checkpoint was written by
  (a resume refuses another configuration);
- :class:`Progress`: the progress bar;
- :func:`write_json_atomic`, :func:`finite`, :func:`provenance`: result files; :func:`read_result` reads
  one back, and a damaged one raises :class:`ResultFileError` naming the file and what to do.

How a learner plugs into the grid runner is described in :mod:`mgvn.runner` (``LearnerSpec``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import uuid
import warnings
from pathlib import Path

import numpy as np
import torch

FRAMES_PER_WINDOW = 2000  # paper Sec. V: "episodes that terminate in every 2000 frames"


# ------------------------------------------------------------------ observations and the curve

def observation_tensor(scene) -> torch.Tensor:
    """``(N, 84, 84, 3) uint8`` view of the scene's observation table, without a copy.

    The table is read-only; torch warns about wrapping read-only arrays, and
    nothing here ever writes to it.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(np.ascontiguousarray(scene.observations))


def record_episodes(curve: list[int], frames_after: int, episodes: int) -> None:
    """Add ``episodes`` to the 2000-frame window holding frame ``frames_after`` (the curve grows as needed)."""
    k = (frames_after - 1) // FRAMES_PER_WINDOW
    while len(curve) <= k:
        curve.append(0)
    curve[k] += episodes


@dataclasses.dataclass
class TrainResult:
    """A finished (or resumed-and-finished) run of any learner."""

    config: object  # the learner's config dataclass (A3CConfig, DQNConfig, ...)
    net: torch.nn.Module
    goals: np.ndarray
    curve: np.ndarray  # (n,) episodes finished in each 2000-frame window
    frames: int
    wall_time: float  # seconds of training, summed over every sitting of a resumed run
    stats: dict
    scene_set: object | None = None  # the SceneSet of a run with several scenes (goals are its global ids), else None
    scene_curves: np.ndarray | None = None  # (S, n): episodes of each scene's environments per 2000-frame window
    modules: dict = dataclasses.field(default_factory=dict)  # a learner's other trained modules by name (ICM: "icm")

    @property
    def goals_per_scene(self) -> dict[str, list[int]]:
        """``scene name -> its goals`` as local state ids (one entry for a one-scene run)."""
        if self.scene_set is None:
            return {self.config.scene: self.goals.tolist()}
        where, local = self.scene_set.local_ids(self.goals)
        return {name: local[where == k].tolist() for k, name in enumerate(self.scene_set.names)}

    @property
    def curve_frames(self) -> np.ndarray:
        return np.arange(1, len(self.curve) + 1) * FRAMES_PER_WINDOW


class Progress:
    """Frames, frames/s and the latest episodes per 2000 frames, in notebooks and terminals.

    ``tqdm.auto`` draws a widget in Jupyter and a text bar in a terminal. A bar that
    was asked for is still left out when ``$MGVN_PROGRESS`` is ``0``, ``off``,
    ``false`` or ``no``: the book's Sphinx extension (``book/_ext/mgvn_book.py``) sets
    it, so that a book build's kernels keep their logs and pages free of bars.
    """

    QUIET = ("0", "off", "false", "no")

    @classmethod
    def wanted(cls, requested: bool, environ=os.environ) -> bool:
        """Whether to draw a bar: ``requested``, unless ``$MGVN_PROGRESS`` turns bars off."""
        return bool(requested) and environ.get("MGVN_PROGRESS", "").strip().lower() not in cls.QUIET

    def __init__(self, total: int, start: int, enabled: bool, desc: str):
        self.bar = None
        if self.wanted(enabled):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=start, unit="frame", unit_scale=True, desc=desc, smoothing=0.1)

    def update(self, n: int, curve: list[int]) -> None:
        if self.bar is not None:
            self.bar.update(n)
            if len(curve) > 1:
                self.bar.set_postfix_str(f"ep/2000f {curve[-2]}", refresh=False)

    def close(self):
        if self.bar is not None:
            self.bar.close()


# ------------------------------------------------------------------ checkpoints

def save_checkpoint(path: str | Path, payload: dict) -> None:
    """``torch.save(payload)`` atomically: a run killed while saving keeps its previous checkpoint.

    The temporary name is this writer's own (host, process, object): two writers never share one.
    """
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{platform.node()}.{os.getpid()}.{id(payload):x}.tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint's contents (``weights_only=True``: no code is unpickled)."""
    return torch.load(path, weights_only=True)


def config_changes(saved: dict, cfg, ignored=(), before: dict | None = None) -> list[str]:
    """Fields of ``cfg`` (a config dataclass) that differ from ``saved`` (a checkpoint's parsed config).

    ``ignored``: fields that may change on a resume (length, checkpoint interval, speed);
    ``before``: the value of a field the checkpoint predates (default: the field's default).
    """
    mine = dataclasses.asdict(cfg)
    before = {**dataclasses.asdict(type(cfg)()), **(before or {})}
    return sorted(k for k in mine if k not in set(ignored)
                  and json.dumps(mine[k]) != json.dumps(saved.get(k, before[k])))


RESUME_MAY_CHANGE = ("total_frames", "checkpoint_every", "threads_per_worker")  # a resume may lengthen a run


def resume_from(checkpoint, cfg, ignored=RESUME_MAY_CHANGE) -> dict | None:
    """The contents of ``checkpoint`` if it exists (None if not or not given), refused if another config wrote it."""
    if not checkpoint or not Path(checkpoint).exists():
        return None
    d = load_checkpoint(checkpoint)
    diff = config_changes(json.loads(d["config"]), cfg, ignored)
    if diff:
        raise ValueError(f"checkpoint {checkpoint} was written by a different configuration (differs in {diff})")
    return d


# ------------------------------------------------------------------ result files

def scenes_and_envs(cfg, scene, num_envs: int):
    """A learner's scene (or :class:`~mgvn.envs.SceneSet`), its goals (global ids) and its batched environments.

    ``cfg``: a learner's config with ``scene``, ``scenes``, ``scene_seed``, ``num_goals``,
    ``goal_seed``, ``seed`` and ``max_episode_steps`` (and optionally explicit ``goals``);
    ``scene``: a prebuilt scene, or one per name of ``cfg.scenes`` (a sequence or a SceneSet).
    """
    from .envs import BatchedNavigation, MultiSceneNavigation, SceneSet, resolve_goals
    from .scenes.graph import load_scene

    if cfg.scenes is None:
        scene = scene if scene is not None else load_scene(cfg.scene, cfg.scene_seed)
        goals = resolve_goals(scene, getattr(cfg, "goals", None), cfg.num_goals, cfg.goal_seed)
        return scene, goals, BatchedNavigation(scene, goals, num_envs, seed=cfg.seed,
                                               max_episode_steps=cfg.max_episode_steps)
    scenes = scene if scene is not None else [load_scene(name, cfg.scene_seed) for name in cfg.scenes]
    scene_set = scenes if isinstance(scenes, SceneSet) else SceneSet(scenes)
    if scene_set.num_scenes != len(cfg.scenes):
        raise ValueError(f"cfg.scenes names {len(cfg.scenes)} scenes, {scene_set.num_scenes} were passed")
    local = [resolve_goals(sc, None, cfg.num_goals, cfg.goal_seed) for sc in scene_set.scenes]
    env = MultiSceneNavigation(scene_set, local, num_envs, seed=cfg.seed, max_episode_steps=cfg.max_episode_steps)
    return scene_set, env.goals, env


def env_state(env) -> dict:
    """A batched environment's state (:class:`~mgvn.envs.BatchedNavigation`, :class:`~mgvn.envs.MultiSceneNavigation`)
    for a checkpoint: where each environment is, its goal, its episode's steps and the start RNG."""
    return {"state": torch.from_numpy(env.state.copy()), "goal_index": torch.from_numpy(env.goal_index.copy()),
            "steps": torch.from_numpy(env.steps.copy()), "env_rng": json.dumps(env.rng.bit_generator.state)}


def load_env_state(env, d: dict) -> None:
    """Put back what :func:`env_state` saved: the resumed run steps on as the unbroken one would."""
    env.state[:] = d["state"].numpy()
    env.goal_index[:] = d["goal_index"].numpy()
    env.goal = env.goals[env.goal_index]
    env.steps[:] = d["steps"].numpy()
    env.rng.bit_generator.state = json.loads(d["env_rng"])


def finite(x):
    """NaN (e.g. the mean length of no successful episode) becomes null: strict JSON."""
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite(v) for v in x]
    return x


def unique_tmp(path: Path) -> Path:
    """A temporary name beside ``path`` that no other writer (host, process, call) uses."""
    return path.with_name(f"{path.name}.{platform.node()}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")


def write_json_atomic(path: str | Path, payload: dict) -> None:
    """Write JSON to a temporary name of this writer's own, then ``os.replace``: complete or absent."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = unique_tmp(path)
    try:
        tmp.write_text(json.dumps(finite(payload), indent=1, allow_nan=False))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _git_state() -> tuple[str | None, bool | None]:
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "mgvn"], cwd=root,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    return commit, dirty


# The code a process runs is the code it imported: record the commit as of import time,
# so a result written after later commits still names the code that produced it.
_COMMIT_AT_IMPORT = _git_state()


def provenance() -> dict:
    """Where and with what a result was produced."""
    import gymnasium

    from . import __version__

    commit, dirty = _COMMIT_AT_IMPORT
    return {"commit": commit, "library_modified": dirty, "mgvn": __version__, "python": sys.version.split()[0],
            "torch": torch.__version__, "numpy": np.__version__, "gymnasium": gymnasium.__version__,
            "machine": {"node": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count()},
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")}


THREADS_ENV = "MGVN_THREADS"
"""Environment variable capping every learner's torch threads (the book's build sets it to the cores per
kernel when it executes chapters side by side)."""


def thread_cap() -> int | None:
    """The cap of :data:`THREADS_ENV` (a positive integer), or None where it is unset or not one."""
    v = os.environ.get(THREADS_ENV, "").strip()
    return int(v) if v.isdigit() and int(v) > 0 else None


def threads_for(num_workers: int, threads_per_worker: int) -> int:
    """torch threads of one learner: ``threads_per_worker``, or (0) the cores shared among ``num_workers``;
    at most :func:`thread_cap` where ``MGVN_THREADS`` is set."""
    n = threads_per_worker if threads_per_worker > 0 else max(1, (os.cpu_count() or 1) // num_workers)
    cap = thread_cap()
    return n if cap is None else min(n, cap)


class ResultFileError(ValueError):
    """A result file that cannot be read (cut short, not JSON): the message names it and what to do."""


def read_result(path: str | os.PathLike) -> dict:
    """One stored result file; a damaged one raises :class:`ResultFileError` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultFileError(
            f"{path}: not a complete result file ({e}); it was probably cut short (a full disk, an interrupted "
            "copy). Move it aside and run the grid again, which retrains that run") from e
