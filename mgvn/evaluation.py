"""Reference policies and the paper's metrics.

A *policy* here acts on a batch of environments of one scene:

- ``policy.reset(mask)`` forgets the memory of the environments where ``mask`` is
  True (their episodes just began);
- ``policy.act(states, goals, rng) -> actions`` with ``states, goals: (B,) int``.

Every learner's trained network is a policy here too: :class:`NetworkPolicy` (A3C's
actor-critic), :class:`mgvn.baselines.dqn.QPolicy` (DQN's Q-network).

Policies that look at images read them from ``scene.observations[states]``; the
random walk and the shortest-path oracle read nothing but the tables.

Metrics (each a plain function):

- :func:`episodes_per_2000_frames`: the paper's training metric, "the number of
  episodes that terminate in every 2000 frames over all goals" (Sec. V);
- :func:`success_rate`, :func:`spl` (Anderson et al. 2018, Eq. 1), :func:`mean_path_length`.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Sequence

import numpy as np

import torch
import torch.nn.functional as F

from .envs import BatchedNavigation
from .nets import Encoder, MultigoalNet
from .runs import observation_tensor
from .scenes.graph import SceneGraph

FRAMES_PER_POINT = 2000  # paper Sec. V


class RandomPolicy:
    """Uniform over the three actions."""

    def reset(self, mask: np.ndarray) -> None:
        pass

    def act(self, states: np.ndarray, goals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, 3, size=len(states))

    def action_probs(self, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """``(B, 3)``: uniform."""
        return np.full((len(states), 3), 1.0 / 3.0)


class ShortestPathPolicy:
    """The oracle: an action that lowers the shortest-path distance to the goal (ties broken at random)."""

    def __init__(self, scene: SceneGraph):
        self.scene = scene
        D = scene.distances.astype(np.int64)
        self._D = np.where(D < 0, 1 << 30, D)

    def reset(self, mask: np.ndarray) -> None:
        pass

    def act(self, states: np.ndarray, goals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        nxt = self.scene.transitions[states]  # (B, 3)
        d = self._D[nxt, np.asarray(goals)[:, None]]  # (B, 3)
        best = d == d.min(1, keepdims=True)
        noise = rng.random(best.shape)
        return np.argmax(np.where(best, noise, -1.0), axis=1)

    def action_probs(self, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """``(B, 3)``: uniform over the actions that lower the distance to the goal (what ``act`` samples)."""
        nxt = self.scene.transitions[np.asarray(states)]
        d = self._D[nxt, np.asarray(goals)[:, None]]
        best = (d == d.min(1, keepdims=True)).astype(float)
        return best / best.sum(1, keepdims=True)


# ----------------------------------------------------------------------------- metrics

def episodes_per_2000_frames(episode_ends: np.ndarray, frames: int | None = None) -> float:
    """Episodes finished per 2000 frames.

    ``episode_ends``: ``(F,)`` bool, one entry per frame (all environments'
    frames in order), True where an episode reached its goal; ``frames``
    defaults to ``len(episode_ends)``.
    """
    episode_ends = np.asarray(episode_ends, dtype=bool)
    frames = len(episode_ends) if frames is None else int(frames)
    if frames <= 0:
        raise ValueError("frames must be positive")
    return float(episode_ends.sum()) * FRAMES_PER_POINT / frames


def episodes_per_2000_frames_curve(episode_ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The training curve: ``(frames at the end of each 2000-frame window, episodes in it)``."""
    e = np.asarray(episode_ends, dtype=bool)
    n = len(e) // FRAMES_PER_POINT
    counts = e[: n * FRAMES_PER_POINT].reshape(n, FRAMES_PER_POINT).sum(1)
    return (np.arange(1, n + 1) * FRAMES_PER_POINT), counts


def success_rate(successes: Sequence[bool]) -> float:
    s = np.asarray(successes, dtype=bool)
    if len(s) == 0:
        raise ValueError("no episodes")
    return float(s.mean())


def spl(successes: Sequence[bool], shortest: Sequence[int], taken: Sequence[int]) -> float:
    """Success weighted by path length: ``mean(S_i * l_i / max(p_i, l_i))`` (Anderson et al. 2018).

    ``shortest`` are the shortest-path lengths ``l_i`` (actions), ``taken`` the
    agent's path lengths ``p_i``.
    """
    s = np.asarray(successes, dtype=float)
    l = np.asarray(shortest, dtype=float)
    p = np.asarray(taken, dtype=float)
    if not (len(s) == len(l) == len(p)) or len(s) == 0:
        raise ValueError("successes, shortest and taken must be non-empty and of one length")
    if (l < 0).any() or (p < 0).any():
        raise ValueError("path lengths must be non-negative")
    return float(np.mean(s * l / np.maximum(np.maximum(p, l), 1e-12)))


def mean_path_length(taken: Sequence[int], successes: Sequence[bool] | None = None) -> float:
    """Mean path length, of the successful episodes only when ``successes`` is given."""
    p = np.asarray(taken, dtype=float)
    if successes is not None:
        p = p[np.asarray(successes, dtype=bool)]
    return float(p.mean()) if len(p) else float("nan")


# -------------------------------------------------------------------------- evaluators

def run_frames(scene: SceneGraph, policy, goals: Sequence[int], frames: int, num_envs: int = 16,
               seed: int = 0) -> np.ndarray:
    """Run ``policy`` for ``frames`` frames on ``num_envs`` environments; ``(F,)`` bool episode ends."""
    env = BatchedNavigation(scene, goals, num_envs, seed=seed)
    rng = np.random.default_rng(seed + 1)
    policy.reset(np.ones(num_envs, dtype=bool))
    steps = -(-frames // num_envs)
    ends = np.zeros((steps, num_envs), dtype=bool)
    for t in range(steps):
        r = env.step(policy.act(env.state, env.goal, rng))
        ends[t] = r.terminated
        policy.reset(r.terminated | r.truncated)
    return ends.reshape(-1)[:frames]


def evaluate_frames(scene: SceneGraph, policy, goals: Sequence[int], frames: int = 20_000,
                    num_envs: int = 16, seed: int = 0) -> float:
    """The paper's metric for ``policy``: episodes per 2000 frames over all goals."""
    return episodes_per_2000_frames(run_frames(scene, policy, goals, frames, num_envs, seed))


@dataclasses.dataclass(frozen=True)
class EpisodeStats:
    """Outcome of fixed-start episodes, each ``(E,)``."""

    goal: np.ndarray
    start: np.ndarray
    success: np.ndarray
    length: np.ndarray
    shortest: np.ndarray

    @property
    def success_rate(self) -> float:
        return success_rate(self.success)

    @property
    def spl(self) -> float:
        return spl(self.success, self.shortest, self.length)

    @property
    def mean_length(self) -> float:
        return mean_path_length(self.length, self.success)

    def summary(self) -> dict:
        return {"episodes": int(len(self.success)), "success_rate": self.success_rate, "spl": self.spl,
                "mean_length": self.mean_length, "mean_shortest": float(np.mean(self.shortest))}


def evaluate_episodes(scene: SceneGraph, policy, goals: Sequence[int], episodes_per_goal: int = 20,
                      max_steps: int = 500, seed: int = 0) -> EpisodeStats:
    """Episodes from seeded random starts to each goal, capped at ``max_steps`` actions.

    All episodes run side by side; an episode counts as a success when it stands
    on its goal within the cap (the cap is ours; Sec. V-D of the paper states none).
    """
    rng = np.random.default_rng(seed)
    goals = np.repeat(np.asarray(goals, dtype=np.int64), episodes_per_goal)
    reach = scene.distances[:, goals] > 0  # (N, E): starts that are not the goal and can reach it
    start = np.array([rng.choice(np.flatnonzero(reach[:, e])) for e in range(len(goals))])
    shortest = scene.distances[start, goals].astype(np.int64)
    state = start.copy()
    done = np.zeros(len(goals), dtype=bool)
    length = np.zeros(len(goals), dtype=np.int64)
    policy.reset(np.ones(len(goals), dtype=bool))
    for _ in range(max_steps):
        a = policy.act(state, goals, rng)
        state = np.where(done, state, scene.transitions[state, a])
        length += ~done
        done |= state == goals
        if done.all():
            break
    return EpisodeStats(goals, start, done, length, shortest)


# -------------------------------------------------------------------------- trained networks

def sample_rows(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row of ``p: (B, A)``, drawn as ``[rng.choice(A, p=row / row.sum()) for row in p]`` would.

    The same uniform draws and the same cumulative-sum rule as ``Generator.choice``, for
    all rows at once (a Python loop over the rows cost a third of an evaluation).
    """
    p = p / p.sum(1, keepdims=True)
    cdf = p.cumsum(1)
    cdf /= cdf[:, -1:]
    u = rng.random(len(p))
    return np.minimum((cdf <= u[:, None]).sum(1), p.shape[1] - 1)


class NetworkPolicy:
    """A trained network as a policy (see :mod:`mgvn.evaluation`): greedy or sampling.

    Goal features are encoded once per goal and cached (exact: no gradients while acting).
    ``branch``: the scene index of ``scene`` among the scenes a multibranch network was
    trained on (its fully connected layers' branch); a one-branch network needs none.
    """

    def __init__(self, net: MultigoalNet, scene: SceneGraph, greedy: bool = True, branch: int | None = None):
        if net.branches > 1 and (isinstance(branch, bool) or not isinstance(branch, int)
                                 or not 0 <= branch < net.branches):
            raise ValueError(f"a multibranch network ({net.branches} scenes) acts in one scene's branch: give "
                             f"branch=0..{net.branches - 1} (the scene's index in the run's scenes), got {branch!r}")
        self.net, self.scene, self.greedy = net.eval(), scene, greedy
        self.branch = branch if net.branches > 1 else None
        self.obs = observation_tensor(scene)
        self.inputs = Encoder.preprocess(self.obs)  # (N, 3, 84, 84): the encoder's input for every view, once
        self._goal_row = np.full(scene.num_states, -1, dtype=np.int64)  # state -> row of _goal_table
        self._goal_table = torch.zeros(0, net.encoder.fc.out_features)
        self.lstm_state = None
        self._reset = None

    def _goal_features(self, goals: np.ndarray) -> torch.Tensor:
        missing = np.unique(goals[self._goal_row[goals] < 0])
        if len(missing):
            self._goal_row[missing] = len(self._goal_table) + np.arange(len(missing))
            self._goal_table = torch.cat([self._goal_table,
                                          self.net.encoder(self.inputs[torch.from_numpy(missing)], self.branch)])
        return self._goal_table[torch.from_numpy(self._goal_row[goals])]

    def reset(self, mask: np.ndarray) -> None:
        mask = torch.as_tensor(np.asarray(mask, dtype=bool))
        if self.lstm_state is None or len(self.lstm_state[0]) != len(mask):
            self.lstm_state = self.net.initial_state(len(mask))
            self._reset = torch.ones(len(mask), dtype=torch.bool)
        else:
            self._reset = self._reset | mask

    @torch.no_grad()
    def _forward(self, states, goals):
        if self.lstm_state is None or len(self.lstm_state[0]) != len(states):
            self.reset(np.ones(len(states), dtype=bool))
        f_s = self.net.encoder(self.inputs[torch.as_tensor(np.asarray(states, dtype=np.int64))], self.branch)
        self.lstm_state = self.net.recur(f_s, self.lstm_state, self._reset)
        self._reset = torch.zeros(len(states), dtype=torch.bool)
        goal_features = self._goal_features(np.asarray(goals, dtype=np.int64))
        logits, _ = self.net.heads(self.net.h_a(f_s, goal_features, self.branch), self.lstm_state[0], self.branch)
        return logits

    def act(self, states, goals, rng: np.random.Generator) -> np.ndarray:
        logits = self._forward(states, goals)
        if self.greedy:
            return logits.argmax(-1).numpy()
        p = F.softmax(logits, -1).numpy().astype(np.float64)
        return sample_rows(p, rng)

    def action_probs(self, states, goals) -> np.ndarray:
        """``(B, 3)`` action probabilities at the next step (advances the LSTM like ``act``)."""
        return F.softmax(self._forward(states, goals), -1).numpy()


# -------------------------------------------------------------------------- checkpoints

CHECKPOINT_KEYS = ("model", "config")  # what evaluating a checkpoint of mgvn.a3c.train needs


def read_checkpoint(path, scene_learner: bool = True) -> dict:
    """A training checkpoint (:func:`mgvn.runs.load_checkpoint`) with its ``config`` parsed to a dict.

    ``scene_learner``: the config must be one of the scene learners' (A3C and the baselines, which name
    a ``scene``); ``False`` takes any learner's, such as the generalisation learner's (``rooms``).

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the
    file and the problem for anything else: not a regular file (checked before it
    is opened, so a FIFO never blocks), empty, truncated, not a PyTorch file, or
    a PyTorch file that is not a checkpoint.
    """
    import os
    import pickle
    import stat
    import zipfile

    from .runs import load_checkpoint

    path = str(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such checkpoint file") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else \
            "a socket" if stat.S_ISSOCK(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or \
            stat.S_ISBLK(st.st_mode) else "not a regular file"
        raise ValueError(f"{path}: is {kind}, not a checkpoint file")
    if st.st_size == 0:
        raise ValueError(f"{path}: empty file, not a checkpoint")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not zipfile.is_zipfile(path):
        if head == b"PK\x03\x04":
            raise ValueError(f"{path}: truncated checkpoint (the end of its zip archive is missing); "
                             "was it copied or written completely?")
        raise ValueError(f"{path}: not a PyTorch checkpoint (written by torch.save, as training does)")
    try:
        d = load_checkpoint(path)
    except pickle.UnpicklingError:  # objects other than tensors and plain data
        raise ValueError(f"{path}: a PyTorch file holding objects other than tensors and plain data; "
                         "not an mgvn checkpoint") from None
    except (RuntimeError, OSError, EOFError, KeyError, ValueError, TypeError, AttributeError) as e:
        first = (str(e).splitlines() or [type(e).__name__])[0].split(". ")[0]
        raise ValueError(f"{path}: damaged PyTorch file ({first})") from None
    if not isinstance(d, dict) or any(k not in d for k in CHECKPOINT_KEYS):
        holds = f"keys {sorted(map(str, d))[:8]}" if isinstance(d, dict) else f"a {type(d).__name__}"
        raise ValueError(f"{path}: a PyTorch file but not an mgvn training checkpoint (it holds {holds}; "
                         f"a checkpoint holds {list(CHECKPOINT_KEYS)})")
    try:
        config = json.loads(d["config"])
    except (TypeError, ValueError):
        config = None
    if not isinstance(config, dict) or (scene_learner and not isinstance(config.get("scene"), str)) \
            or not isinstance(d["model"], dict):
        wanted = "an A3CConfig" if scene_learner else "a learner's configuration"
        raise ValueError(f"{path}: not an mgvn training checkpoint (its 'config' is not the JSON of {wanted} "
                         "or its 'model' is not a state dict)")
    return {**d, "config": config}
