"""Goal-conditioned A3C with InvDM and MgCl: one trainer, four methods (paper Sec. III-A, III-C, III-D).

Reading order: config, returns and losses (Eq. 1-5), the shared optimizer, one
actor-learner (rollout, then update), the two ways to run learners
(synchronous in-process, or asynchronous processes with Hogwild updates), and
checkpoints. Checkpoints, the curve, the result and the progress bar come from
:mod:`mgvn.runs`; the trained network's policy is :class:`mgvn.evaluation.NetworkPolicy`.

Implementation details, each marked in the code:

1. Each actor-learner steps ``envs_per_worker`` environments of one scene at
   once; ``envs_per_worker=1`` is the paper's A3C thread. Every environment
   cycles through all goals (Sec. V).
2. A rollout is ``t_max`` steps of every environment; the n-step return
   restarts at an episode boundary inside it (Eq. 1).
3. Goal features are encoded once per rollout for the whole goal set instead
   of once per step and environment (exact: the weights do not change within a
   rollout).
4. The LSTM state is carried across rollouts and zeroed where an episode begins.
5. RMSProp statistics are shared by all learners (Hogwild, as in A3C).
6. Workers each run ``threads_per_worker`` torch threads so they never
   oversubscribe the cores.
7. A rollout is acted without gradients (:meth:`Learner.act`), then the network
   runs once more over all its views with gradients, as one batch
   (:meth:`Learner.forward`): the same values, since the weights do not change
   within a rollout, with larger kernels than ``t_max`` steps of ``envs_per_worker``.
8. The shared model, each learner's copy, its gradients and the RMSProp
   statistics are each one flat tensor (:mod:`mgvn.flatparams`): synchronising is
   one copy and each optimizer operation one kernel.
9. Several scenes in one learner (Sec. V-C, ``A3CConfig.scenes``): the scenes'
   tables are concatenated into one :class:`~mgvn.envs.SceneSet` with global state
   ids, so acting and the batched forward stay one encoder call per step over all
   scenes. Environment ``e`` of all learners' environments lives in scene
   ``e % len(scenes)`` and cycles through that scene's goals; the scene of every
   sample is the scene of its environment, and the multibranch network
   (``multibranch=True``) routes each sample through its scene's fully connected
   layers. MgCl relabels with the goals of the environment's own scene only; InvDM
   pairs are consecutive views of one environment, so never cross scenes.
10. ICM, a baseline of Fig. 7 (``method="icm"``, :mod:`mgvn.baselines.icm`): the A3C
    learner with Pathak et al.'s curiosity module. Its bonus is added to each step's
    reward before the n-step returns (:meth:`Learner.curiosity`); the ICM is a second
    shared model with its own RMSProp statistics, stepped on its own loss and clip.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import queue as queue_mod
import time
import traceback
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.multiprocessing as mp
import torch.nn.functional as F

from .envs import BatchedNavigation, MultiSceneNavigation, SceneSet, resolve_goals
from .flatparams import as_flat, flatten_gradients_, flatten_parameters_, views_like
from .baselines.icm import ICM, ICMConfig, combined_reward, icm_loss, rollout_losses
from .invdm import invdm_batch, invdm_loss
from .mgcl import relabel_for_goals
from .nets import Encoder, MultigoalNet
from .evaluation import NetworkPolicy, sample_rows  # noqa: F401  (re-exported: chapters import them from here)
from .resources import check_memory, training_bytes
from .runs import (Progress, TrainResult, config_changes, load_checkpoint, observation_tensor,  # noqa: F401
                   record_episodes, save_checkpoint, threads_for)
from .scenes.graph import SceneGraph, load_scene
from .scenes.spec import CATEGORIES

METHODS = {  # name -> (InvDM, MgCl); Fig. 6's four configurations
    "a3c": (False, False),
    "invdm": (True, False),
    "mgcl": (False, True),
    "invdm+mgcl": (True, True),
}

ICM_METHOD = "icm"  # A3C with the intrinsic curiosity module: a baseline of Fig. 7 (mgvn.baselines.icm)
TRAINER_METHODS = {**METHODS, ICM_METHOD: (False, False)}  # every method this trainer runs -> (InvDM, MgCl)

INVDM_UPDATES = ("separate", "joint")  # A3CConfig.invdm_update
INVDM_ONLY_FIELDS = ("invdm_coef", "invdm_update")  # A3CConfig fields that change nothing without InvDM


@dataclasses.dataclass(frozen=True)
class A3CConfig:
    """Everything that defines a training run."""

    scene: str = "Bathroom"
    """Scene category (Bathroom, Bedroom, LivingRoom, Kitchen); not used when ``scenes`` is given."""
    scenes: tuple[str, ...] | None = None
    """Several scene categories trained by one agent (Sec. V-C); ``None``: the one ``scene``.
    Each is its room ``scene_seed`` with ``num_goals`` goals (chosen with ``goal_seed``);
    environment ``e`` of all ``num_workers * envs_per_worker`` lives in scene ``e % len(scenes)``."""
    multibranch: bool = False
    """The multibranch model of Sec. V-C: one set of fully connected layers per scene (needs
    ``scenes``); False is the single-branch model, every parameter shared."""
    scene_seed: int = 0
    """Which generated room of the category."""
    num_goals: int = 2
    """Goals chosen spread over the room (Fig. 6 uses 2 and 4)."""
    goal_seed: int = 0
    goals: tuple[int, ...] | None = None
    """Explicit goal states (overrides ``num_goals``)."""
    method: str = "a3c"
    """One of ``a3c``, ``invdm``, ``mgcl``, ``invdm+mgcl`` (Fig. 6), or ``icm`` (a baseline of Fig. 7)."""
    total_frames: int = 100_000
    """Frames over all environments of all workers."""
    num_workers: int = 2
    """Actor-learner processes; 1 runs in-process, synchronous and bit-reproducible."""
    envs_per_worker: int = 8
    """Environments each learner steps at once (1 = the paper's A3C thread)."""
    t_max: int = 5  # paper Sec. V
    gamma: float = 0.99  # paper Sec. V
    ent_coef: float = 0.01  # beta, paper Sec. V
    value_coef: float = 0.5  # not given in the paper; the A3C default
    invdm_coef: float = 0.3
    """Weight of the InvDM (Eq. 5); not given in the paper. With ``invdm_update="separate"`` it
    scales the InvDM's RMSProp step against A3C's; 0.3 had the best whole-run score of 0.1-10 in
    a pilot (Bathroom, 4 goals, seeds 10-11; results/pilot-invdm-weight/). With ``"joint"`` it
    weights the loss; the summed-loss Fig. 6 grid used 10 (book chapter 3)."""
    invdm_update: str = "separate"
    """How the InvDM's gradient reaches the shared layers (:meth:`Learner.apply_gradients`):
    ``separate`` (each loss clipped and normalised by RMSProp on its own, steps summed) or
    ``joint`` (one loss ``L_A3C + invdm_coef * L_InvDM``, one clip, one set of statistics)."""
    lr: float = 7e-4  # not given in the paper; Zhu et al. sampled about 7e-4 (book: How we read the paper, read-learning-rate)
    rmsprop_alpha: float = 0.99  # paper Sec. V
    # DEVIATION: the paper's "exploration rate 0.1" (Sec. V) read as RMSProp's epsilon damps
    # every step to about lr * g / 0.1 with PyTorch's RMSProp; with lr 7e-4 that learns nothing
    # in our budgets (book chapter 2 measures it). We use 1e-5 with gradient clipping 0.5.
    # (book: How we read the paper, read-rmsprop-eps)
    rmsprop_eps: float = 1e-5
    eps_inside_sqrt: bool = False
    """TensorFlow's RMSProp adds epsilon inside the square root; PyTorch's outside."""
    max_grad_norm: float = 0.5
    clip_per_part: bool = True
    """Clip each part of the network on its own (:func:`clip_grad_norm_by_part`); False clips
    the whole gradient at once, as the A3C codes do."""
    init: str = "orthogonal"
    """``MultigoalNet`` initialisation: ``orthogonal`` or ``pytorch`` (each layer's default)."""
    seed: int = 0
    threads_per_worker: int = 0
    """torch threads in each learner; 0 = cores // num_workers."""
    checkpoint_every: int = 50_000
    """Frames between checkpoints."""
    max_episode_steps: int = 5000
    icm: ICMConfig = ICMConfig()
    """The curiosity module's settings (Pathak et al.'s code, :mod:`mgvn.baselines.icm`); used by ``method="icm"`` only."""

    def __post_init__(self):
        if isinstance(self.scenes, list):  # e.g. read back from JSON
            object.__setattr__(self, "scenes", tuple(self.scenes))
        if isinstance(self.icm, dict):  # read back from JSON
            object.__setattr__(self, "icm", ICMConfig(**self.icm))

    @property
    def scene_names(self) -> tuple[str, ...]:
        """The scenes this run trains in: ``scenes``, or ``(scene,)``."""
        return tuple(self.scenes) if self.scenes is not None else (self.scene,)

    @property
    def num_branches(self) -> int:
        """Branches of the network's fully connected layers: one per scene if ``multibranch``, else 1."""
        return len(self.scenes) if self.multibranch and self.scenes is not None else 1

    @property
    def use_invdm(self) -> bool:
        return TRAINER_METHODS[self.method][0]

    @property
    def use_mgcl(self) -> bool:
        return TRAINER_METHODS[self.method][1]

    @property
    def use_icm(self) -> bool:
        return self.method == ICM_METHOD

    @property
    def frames_per_rollout(self) -> int:
        return self.envs_per_worker * self.t_max

    def validate(self, check_scene: bool = True) -> None:
        """Refuse a configuration that cannot work, before any process starts.

        ``check_scene=False`` when the scene is passed in (its name is then a label).
        """
        problems = []
        if self.scenes is None:
            if check_scene and self.scene not in CATEGORIES:
                problems.append(f"unknown scene {self.scene!r} (choose one of {', '.join(CATEGORIES)})")
            if self.multibranch:
                problems.append("multibranch needs several scenes (scenes=...)")
        elif (isinstance(self.scenes, str) or not isinstance(self.scenes, tuple) or not self.scenes
              or not all(isinstance(x, str) for x in self.scenes)):
            problems.append(f"scenes must be a non-empty tuple of scene names, got {self.scenes!r}")
        else:
            unknown = [x for x in self.scenes if x not in CATEGORIES] if check_scene else []
            if unknown:
                problems.append(f"unknown scene(s) {unknown} in scenes (choose from {', '.join(CATEGORIES)})")
            if len(set(self.scenes)) != len(self.scenes):
                problems.append(f"scenes must not repeat a scene, got {list(self.scenes)}")
            if self.goals is not None:
                problems.append("explicit goals are for one scene; with scenes, give num_goals (goals per scene)")
            if isinstance(self.num_workers, int) and isinstance(self.envs_per_worker, int) and \
                    self.num_workers * self.envs_per_worker < len(self.scenes):
                problems.append(f"{self.num_workers} x {self.envs_per_worker} environments cannot cover "
                                f"{len(self.scenes)} scenes (each scene needs at least one environment)")
        if not isinstance(self.multibranch, bool):
            problems.append(f"multibranch must be True or False, got {self.multibranch!r}")
        if self.method not in TRAINER_METHODS:
            problems.append(f"unknown method {self.method!r} (choose one of {', '.join(TRAINER_METHODS)})")
        if not isinstance(self.icm, ICMConfig):
            problems.append(f"icm must be an ICMConfig, got {self.icm!r}")
        for name in ("lr", "rmsprop_eps", "gamma", "max_grad_norm"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("t_max", "num_workers", "envs_per_worker", "total_frames", "checkpoint_every", "num_goals"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                problems.append(f"{name} must be a positive integer, got {v!r}")
        if self.invdm_update not in INVDM_UPDATES:
            problems.append(f"unknown invdm_update {self.invdm_update!r} (choose one of {', '.join(INVDM_UPDATES)})")
        if self.init not in MultigoalNet.INITS:
            problems.append(f"unknown init {self.init!r} (choose one of {', '.join(MultigoalNet.INITS)})")
        if not 0 < self.gamma <= 1:
            problems.append(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.rmsprop_alpha < 1:
            problems.append(f"rmsprop_alpha must be in (0, 1), got {self.rmsprop_alpha}")
        for name in ("ent_coef", "value_coef", "invdm_coef"):
            if getattr(self, name) < 0:
                problems.append(f"{name} must be non-negative, got {getattr(self, name)}")
        if problems:
            raise ValueError("invalid A3CConfig: " + "; ".join(problems))


# ------------------------------------------------------------------ returns and losses

def n_step_returns(rewards: torch.Tensor, dones: torch.Tensor, bootstrap: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. 1: ``R_t = r_t + gamma * R_{t+1}``, with ``R_T = V(s_T, g)`` and 0 past an episode end.

    ``rewards, dones: (T, B)``, ``bootstrap: (B,)`` -> ``(T, B)``.
    """
    T = rewards.shape[0]
    R = bootstrap
    out = torch.empty_like(rewards)
    for t in reversed(range(T)):
        R = rewards[t] + gamma * R * (1.0 - dones[t].float())
        out[t] = R
    return out


def a3c_losses(logits: torch.Tensor, values: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor):
    """Eq. 2-4 summed over samples: ``(policy_loss, value_loss, entropy)``.

    ``policy_loss = -sum log pi(a|s,g) (R - V)`` (advantage not differentiated),
    ``value_loss = sum (R - V)^2``, ``entropy = sum H(pi(.|s,g))``. Shapes: ``logits (..., 3)``,
    the others ``(...)``.
    """
    logp = F.log_softmax(logits, dim=-1)
    logp_a = logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    advantage = returns - values
    policy_loss = -(logp_a * advantage.detach()).sum()
    value_loss = advantage.pow(2).sum()
    entropy = -(logp.exp() * logp).sum()
    return policy_loss, value_loss, entropy


def clip_grad_norm_by_part(net: MultigoalNet, max_norm: float) -> float:
    """Clip the gradient norm of each part of the network to ``max_norm``; return the total norm.

    The parts are :meth:`MultigoalNet.clip_groups`: the encoder and ``h_a`` (trained by A3C
    and InvDM), the A3C heads (LSTM, policy, value) and the InvDM head.
    """
    # DEVIATION: clipped per part, not over the whole network as in the A3C codes. With InvDM on
    # (weight 10), its gradient norm was 20-60 against the A3C gradient's 0.01-0.05 on the
    # Bathroom, so one global clip at 0.5 scaled the A3C heads' gradient by whatever the InvDM
    # gradient was at that update, and the policy's entropy fell to 0.08 by 48k frames (Chapter
    # 3 plots the stored trace). Without InvDM the two differ only in the rare updates whose A3C
    # gradient exceeds the clip (its mean norm was 0.01-0.05 in the same measurement).
    # (book: How we read the paper, read-clip-per-part)
    norms = [_clip_grad_norm(params, max_norm) for params in net.clip_groups().values()]
    return float(torch.linalg.vector_norm(torch.stack(norms)))


def _clip_grad_norm(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_``, in one norm and one scaling where the gradients are one flat tensor."""
    flat = as_flat([p.grad for p in params])
    if flat is None:
        return torch.nn.utils.clip_grad_norm_(params, max_norm)
    norm = torch.linalg.vector_norm(flat)
    flat.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))  # what clip_grad_norm_ does
    return norm


# ------------------------------------------------------------------ shared optimizer

class SharedRMSprop:
    """RMSProp whose statistics live in shared memory, stepped by every learner (Hogwild).

    ``v <- alpha v + (1 - alpha) g^2``; ``theta <- theta - lr g / (sqrt(v) + eps)``
    (PyTorch) or ``/ sqrt(v + eps)`` (TensorFlow, ``eps_inside_sqrt``).
    """

    def __init__(self, params: Sequence[torch.Tensor], square_avg: Sequence[torch.Tensor], lr: float,
                 alpha: float, eps: float, eps_inside_sqrt: bool = False):
        self.params = list(params)
        self.square_avg = list(square_avg)
        self.lr, self.alpha, self.eps, self.inside = lr, alpha, eps, eps_inside_sqrt
        self._flat = (as_flat(self.params), as_flat(self.square_avg))  # see step()
        self._denom = torch.empty_like(self._flat[1]) if self._flat[1] is not None else None  # reused by every step

    @staticmethod
    def make_state(params: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Zero statistics shaped like ``params``, in shared memory (views into one flat tensor)."""
        return views_like(torch.zeros(sum(p.numel() for p in params)).share_memory_(), params)

    @torch.no_grad()
    def step(self, grads: Sequence[torch.Tensor]) -> None:
        flat_p, flat_v = self._flat
        flat_g = as_flat(grads) if flat_p is not None and flat_v is not None else None
        if flat_g is not None:  # parameters, statistics and gradients each one tensor: one kernel per line below
            self._rmsprop(flat_p, flat_v, flat_g, self._denom)
            return
        for p, v, g in zip(self.params, self.square_avg, grads):
            if g is None:  # a part the method does not train (the InvDM head without InvDM)
                continue
            self._rmsprop(p, v, g)

    def _rmsprop(self, p: torch.Tensor, v: torch.Tensor, g: torch.Tensor, denom: torch.Tensor | None = None) -> None:
        v.mul_(self.alpha).addcmul_(g, g, value=1 - self.alpha)
        if denom is None:
            denom = torch.empty_like(v)
        if self.inside:
            torch.add(v, self.eps, out=denom).sqrt_()
        else:
            torch.sqrt(v, out=denom).add_(self.eps)
        p.addcdiv_(g, denom, value=-self.lr)


# ------------------------------------------------------------------ one actor-learner

def _scene_tables(scene: SceneGraph | SceneSet) -> dict:
    """What a learner needs of a scene besides the observations (small, picklable)."""
    if isinstance(scene, SceneSet):
        return {"scene_set": [_scene_tables(sc) for sc in scene.scenes], "offsets": scene.offsets.tolist()}
    return {"name": scene.name, "transitions": np.asarray(scene.transitions), "distances": np.asarray(scene.distances),
            "cells": np.asarray(scene.cells), "headings": np.asarray(scene.headings),
            "goal_candidates": np.asarray(scene.goal_candidates)}


def _scene_from_tables(tables: dict, observations: np.ndarray) -> SceneGraph | SceneSet:
    if "scene_set" in tables:  # each scene's views are a slice of the one (shared) table
        o = tables["offsets"]
        return SceneSet([_scene_from_tables(t, observations[o[k]:o[k + 1]]) for k, t in enumerate(tables["scene_set"])],
                        observations=observations)
    return SceneGraph(tables["name"], observations, tables["transitions"], tables["distances"], tables["cells"],
                      tables["headings"], tables["goal_candidates"])


class Rollout(NamedTuple):
    """``t_max`` steps of every environment, acted without gradients. Shapes ``(T, B)`` unless noted."""

    states: torch.Tensor  # long: the view in which each action was taken
    goal_slots: torch.Tensor  # long: the goal acted for, as an index into the learner's goals
    actions: torch.Tensor  # long
    rewards: torch.Tensor  # float32
    dones: torch.Tensor  # bool: the episode ended at this step (goal reached or step cap)
    episode_starts: torch.Tensor  # bool: an episode began at this step (its LSTM state starts at zero)
    reached: np.ndarray  # int64: the state each action led to, before any reset (for MgCl)
    lstm_start: tuple[torch.Tensor, torch.Tensor]  # (B, 256) each: the LSTM state before step 0
    bootstrap_value: torch.Tensor  # (B,): V(s_T, g_T) after the last step (Eq. 1)
    goals_reached: int
    episode_lengths: list[int]
    goals_reached_per_scene: list[int] | None = None  # (S,) with several scenes, else None


class RolloutOutputs(NamedTuple):
    """The network on a whole rollout at once, with gradients. Shapes ``(T, B, ...)``."""

    features: torch.Tensor  # (T, B, 256): f_s of every state of the rollout
    goal_features: torch.Tensor  # (G, 256): f_g of every goal of the task
    lstm_h: torch.Tensor  # (T, B, 256): h_s
    logits: torch.Tensor  # (T, B, 3)
    values: torch.Tensor  # (T, B)


def _timed(phase: str):
    """Add the wall time of a :class:`Learner` method to ``learner.timing[phase]``."""

    def wrap(method):
        @functools.wraps(method)
        def timed(self, *args, **kwargs):
            start = time.perf_counter()
            try:
                return method(self, *args, **kwargs)
            finally:
                self.timing[phase] += time.perf_counter() - start

        return timed

    return wrap


class Learner:
    """One actor-learner: its environments, its local copy of the network, its memory."""

    PHASES = ("sync", "act", "curiosity", "forward", "backward", "optimizer")

    def __init__(self, cfg: A3CConfig, rank: int, scene: SceneGraph, obs_table: torch.Tensor,
                 goals: np.ndarray, shared_net: MultigoalNet, optimizer: SharedRMSprop,
                 inputs: torch.Tensor | None = None, invdm_optimizer: SharedRMSprop | None = None,
                 shared_icm: ICM | None = None, icm_optimizer: SharedRMSprop | None = None,
                 icm_inputs: torch.Tensor | None = None):
        self.cfg, self.rank = cfg, rank
        seed = cfg.seed + 10_000 * rank  # STYLE: one seed in, seed + 10_000 * worker_id per worker
        self.scene, self.obs_table = scene, obs_table  # (N, 84, 84, 3) uint8, shared
        # the encoder's input for every view, computed once: (N, 3, 84, 84) float32 (may be shared)
        self.inputs = inputs if inputs is not None else Encoder.preprocess(obs_table)
        self.goals = goals
        B = cfg.envs_per_worker
        self.env_scene = self.goal_scene = None  # (B,), (G,): the scene of each environment and goal (several scenes)
        if isinstance(scene, SceneSet):  # detail 9: global state ids; goals scene after scene
            where, local = scene.local_ids(goals)
            self.env = MultiSceneNavigation(scene, [local[where == k] for k in range(scene.num_scenes)], B, seed=seed,
                                            max_episode_steps=cfg.max_episode_steps, env_offset=rank * B)
            if not np.array_equal(self.env.goals, goals):
                raise ValueError("with several scenes, goals must be listed scene after scene (as _prepare lists them)")
            self.env_scene = torch.from_numpy(self.env.scene_of_env)
            self.goal_scene = torch.from_numpy(self.env.goal_scene)
        else:
            self.env = BatchedNavigation(scene, goals, B, seed=seed, max_episode_steps=cfg.max_episode_steps)
        self.transitions = np.ascontiguousarray(scene.transitions, dtype=np.int64)  # (N, 3)
        self.shared_net, self.optimizer = shared_net, optimizer
        self.invdm_optimizer = invdm_optimizer  # the InvDM's own statistics (invdm_update="separate")
        if separate_invdm(cfg) and invdm_optimizer is None:
            raise ValueError('invdm_update="separate" needs an invdm_optimizer (see make_optimizers)')
        torch.manual_seed(seed)
        self.net = MultigoalNet(branches=cfg.num_branches)
        # the scene of every sample as the branched layers read it, routed once (None: one branch, nothing to select)
        self.branched = self.net.branches > 1
        self.branch_env = self.branch_goal = self.branch_steps = self.branch_views = None
        if self.branched:
            T, steps = cfg.t_max, self.env_scene.expand(cfg.t_max, -1)
            self.branch_env = self.net.route(self.env_scene)  # (B,): acting
            self.branch_goal = self.net.route(self.goal_scene)  # (G,): the goal images
            self.branch_steps = self.net.route(steps)  # (T, B): the rollout's samples and InvDM pairs
            self.branch_views = self.net.route(torch.cat([steps.flatten(), self.goal_scene]))  # (T * B + G,): forward
        # parameters and gradients as one tensor each (mgvn.flatparams): one copy to synchronise
        self._flat_mine, self._flat_grad = flatten_parameters_(self.net), flatten_gradients_(self.net)
        self._flat_shared = as_flat(list(shared_net.parameters()))
        self.gen = torch.Generator().manual_seed(seed)
        self.lstm_state = self.net.initial_state(B)
        self.episode_starts = torch.ones(B, dtype=torch.bool)  # episodes that begin at the next step
        self.goal_states = torch.as_tensor(goals, dtype=torch.long)  # (G,)
        self.goal_inputs = self.inputs[self.goal_states]  # (G, 3, 84, 84)
        self.prev_f = None  # features of the last view of the previous rollout (for InvDM)
        self.prev_action = torch.zeros(B, dtype=torch.long)
        self.prev_done = torch.ones(B, dtype=torch.bool)
        self.timing = dict.fromkeys(self.PHASES, 0.0)  # seconds per phase
        # ICM (method "icm", detail 10): a local copy of the shared curiosity module, synchronised like the net
        self.icm = None
        if cfg.use_icm:
            if shared_icm is None or icm_optimizer is None:
                raise ValueError('method "icm" needs the shared ICM and its optimizer (see make_icm)')
            self.shared_icm, self.icm_optimizer = shared_icm, icm_optimizer
            self.icm = ICM(cfg.icm)
            self._icm_flat_mine, self._icm_flat_grad = flatten_parameters_(self.icm), flatten_gradients_(self.icm)
            self._icm_flat_shared = as_flat(list(shared_icm.parameters()))
            # the ICM's input for every view, computed once: (N, 1, 42, 42) float32 (may be shared)
            self.icm_inputs = icm_inputs if icm_inputs is not None else icm_input_table(self.icm, obs_table)

    # -- state for bit-identical resume of the synchronous mode
    def state_dict(self) -> dict:
        e = self.env
        return {"env_state": torch.from_numpy(e.state.copy()), "env_goal_index": torch.from_numpy(e.goal_index.copy()),
                "env_steps": torch.from_numpy(e.steps.copy()), "env_rng": json.dumps(e.rng.bit_generator.state),
                "gen": self.gen.get_state(), "h": self.lstm_state[0], "c": self.lstm_state[1],
                "reset_mask": self.episode_starts, "prev_f": self.prev_f if self.prev_f is not None else torch.zeros(0),
                "prev_action": self.prev_action, "prev_done": self.prev_done}

    def load_state_dict(self, d: dict) -> None:
        e = self.env
        e.state[:] = d["env_state"].numpy()
        e.goal_index[:] = d["env_goal_index"].numpy()
        e.goal = e.goals[e.goal_index]
        e.steps[:] = d["env_steps"].numpy()
        e.rng.bit_generator.state = json.loads(d["env_rng"])
        self.gen.set_state(d["gen"])
        self.lstm_state = (d["h"], d["c"])
        self.episode_starts = d["reset_mask"]
        self.prev_f = d["prev_f"] if d["prev_f"].numel() else None
        self.prev_action, self.prev_done = d["prev_action"], d["prev_done"]

    def rollout_and_update(self) -> dict:
        """Algorithm 1 for one rollout of every environment; returns its statistics."""
        cfg, net = self.cfg, self.net
        self.sync_weights()  # theta' = theta
        rollout = self.act()  # t_max steps of every environment
        rewards, icm_stats = (rollout.rewards, {}) if self.icm is None else self.curiosity(rollout)
        returns = n_step_returns(rewards, rollout.dones, rollout.bootstrap_value, cfg.gamma)  # Eq. 1
        out = self.forward(rollout)  # the same steps again, with gradients, in one batch
        policy_loss, value_loss, entropy = a3c_losses(out.logits, out.values, rollout.actions, returns)  # Eq. 2-4
        n_samples = rollout.actions.numel()
        stats = {"frames": n_samples, "episodes": rollout.goals_reached, "episode_lengths": rollout.episode_lengths,
                 **icm_stats}
        if rollout.goals_reached_per_scene is not None:
            stats["episodes_per_scene"] = rollout.goals_reached_per_scene
        # MgCl: extra rollouts for the other goals passed on the way (Algorithm 1)
        relabelled = 0
        if cfg.use_mgcl and len(self.goals) > 1:
            steps, envs, goal_slots, goal_returns = self.relabel(rollout)
            if len(steps):
                branch = self.net.route(self.env_scene[envs]) if self.branched else None
                logits, values = net.heads(net.h_a(out.features[steps, envs], out.goal_features[goal_slots], branch),
                                           out.lstm_h[steps, envs], branch)
                pl, vl, en = a3c_losses(logits, values, rollout.actions[steps, envs], goal_returns)
                policy_loss, value_loss, entropy = policy_loss + pl, value_loss + vl, entropy + en
                relabelled = len(steps)
        stats["relabelled"] = relabelled
        loss = (policy_loss + cfg.value_coef * value_loss - cfg.ent_coef * entropy) / n_samples
        # InvDM (Eq. 5): pairs (x_{t-1}, x_t) labelled a_{t-1}; row 0 pairs with the previous rollout
        invdm = None
        if cfg.use_invdm:
            before, after, labels, valid = invdm_batch(out.features, rollout.actions, rollout.dones, self.prev_f,
                                                       self.prev_action, self.prev_done)
            invdm, accuracy, n_pairs = invdm_loss(net.invdm_logits(before, after, self.branch_steps), labels, valid)
            stats.update(invdm_loss=float(invdm.detach()), invdm_acc=accuracy, invdm_pairs=n_pairs)
        self.prev_f, self.prev_action, self.prev_done = (out.features[-1].detach(), rollout.actions[-1].clone(),
                                                         rollout.dones[-1].clone())
        stats.update(self.apply_gradients(loss, invdm))  # clipped, then RMSProp on the shared model (Hogwild)
        stats.update(loss=float(loss.detach()), policy_loss=float(policy_loss.detach()) / n_samples,
                     value_loss=float(value_loss.detach()) / n_samples, entropy=float(entropy.detach()) / n_samples)
        return stats

    # -- the steps of an update


    @_timed("sync")
    def sync_weights(self) -> None:
        """``theta' = theta``: copy the shared parameters into this learner's network."""
        with torch.no_grad():
            if self._flat_shared is not None:
                self._flat_mine.copy_(self._flat_shared)
                return
            for mine, shared in zip(self.net.parameters(), self.shared_net.parameters()):
                mine.copy_(shared)

    @_timed("act")
    @torch.no_grad()
    def act(self) -> Rollout:
        """Step every environment ``t_max`` times with the current policy, without gradients.

        The LSTM state is carried across rollouts and zeroed where an episode begins
        (detail 4); the goal images are encoded once per rollout (detail 3).
        """
        cfg, net, env = self.cfg, self.net, self.env
        T, B = cfg.t_max, cfg.envs_per_worker
        # DEVIATION: with envs_per_worker > 1 the rollout is a fixed window of t_max steps that is
        # not cut at a terminal; the n-step return restarts at the episode boundary instead (same
        # targets as A3C's, batched over environments so 16 of them fit on 2 cores).
        # (book: How we read the paper, read-fixed-windows)
        states, goal_slots, actions = (torch.empty(T, B, dtype=torch.long) for _ in range(3))
        rewards, dones, starts = torch.empty(T, B), torch.empty(T, B, dtype=torch.bool), torch.empty(T, B, dtype=torch.bool)
        reached = np.empty((T, B), dtype=np.int64)
        goals_reached, lengths = 0, []
        per_scene = None if self.env_scene is None else np.zeros(self.env.scene_set.num_scenes, np.int64)
        be = self.branch_env  # (B,) or None
        f_goals = net.encoder(self.goal_inputs, self.branch_goal)  # (G, 256)
        lstm_start = h, c = self.lstm_state
        for t in range(T):
            states[t], goal_slots[t], starts[t] = torch.from_numpy(env.state), torch.from_numpy(env.goal_index), self.episode_starts
            f_s = net.encoder(self.inputs[states[t]], be)
            h, c = net.recur(f_s, (h, c), starts[t])
            logits, _ = net.heads(net.h_a(f_s, f_goals[goal_slots[t]], be), h, be)
            actions[t] = torch.multinomial(F.softmax(logits, -1), 1, generator=self.gen).squeeze(-1)
            a = actions[t].numpy()
            reached[t] = self.transitions[env.state, a]
            episode_steps = env.steps + 1
            step = env.step(a)
            # DEVIATION: an episode cut by the step cap (5000 actions, read-episode-cap) is treated
            # as terminal in the returns instead of bootstrapping from its last state.
            # (book: How we read the paper, read-cap-terminal)
            dones[t] = torch.from_numpy(step.terminated | step.truncated)
            rewards[t] = torch.from_numpy(step.reward)
            goals_reached += int(step.terminated.sum())
            if per_scene is not None:
                per_scene += np.bincount(env.scene_of_env[step.terminated], minlength=len(per_scene))
            lengths.extend(episode_steps[step.terminated].tolist())
            self.episode_starts = dones[t].clone()
        # bootstrap V(s_T, g_T) (Eq. 1); n_step_returns ignores it where the episode ended
        f_last = net.encoder(self.inputs[torch.from_numpy(env.state)], be)
        h_last, _ = net.recur(f_last, (h, c), self.episode_starts)
        _, bootstrap = net.heads(net.h_a(f_last, f_goals[torch.from_numpy(env.goal_index)], be), h_last, be)
        self.lstm_state = (h, c)
        return Rollout(states, goal_slots, actions, rewards, dones, starts, reached, lstm_start, bootstrap,
                       goals_reached, lengths, None if per_scene is None else per_scene.tolist())

    @_timed("forward")
    def forward(self, rollout: Rollout) -> RolloutOutputs:
        """The network on every step of ``rollout`` with gradients: one encoder call for all views.

        The weights have not changed since :meth:`act` (they change only in the update),
        so this recomputes exactly what acting computed, as one batch of ``T * B`` views and
        the ``G`` goals instead of ``T`` batches of ``B``: the same gradients, larger kernels.
        """
        net = self.net
        T, B = rollout.actions.shape
        branch = self.branch_steps  # (T, B) or None
        f = net.encoder(self.inputs[torch.cat([rollout.states.flatten(), self.goal_states])], self.branch_views)
        features, goal_features = f[:T * B].view(T, B, -1), f[T * B:]
        h, c = rollout.lstm_start
        lstm_h = []
        for t in range(T):
            h, c = net.recur(features[t], (h, c), rollout.episode_starts[t])
            lstm_h.append(h)
        lstm_h = torch.stack(lstm_h)
        logits, values = net.heads(net.h_a(features, goal_features[rollout.goal_slots], branch), lstm_h, branch)
        return RolloutOutputs(features, goal_features, lstm_h, logits, values)

    @_timed("curiosity")
    def curiosity(self, rollout: Rollout) -> tuple[torch.Tensor, dict]:
        """ICM (detail 10): the rewards with the curiosity bonus, ``(T, B)``, and the ICM's statistics.

        Pathak et al. Eq. 6: ``r_int = eta / 2 ||f(phi(s_t), a_t) - phi(s_{t+1})||^2`` on every
        step's transition ``(states[t], actions[t], reached[t])`` (the view the action led to,
        the goal's view included), computed with the ICM as it was while acting; then ``r_ext +
        r_int``, clipped (:func:`~mgvn.baselines.icm.combined_reward`). The ICM then takes one
        step on its loss (Eq. 7 with the code's scale) over the same transitions: its gradient
        clipped at ``icm.max_grad_norm`` on its own and stepped with its own RMSProp statistics.
        The bonus carries no gradient into the policy, the policy's loss none into the ICM.
        """
        icm_cfg, icm = self.cfg.icm, self.icm
        with torch.no_grad():
            self._icm_flat_mine.copy_(self._icm_flat_shared)
        T, B = rollout.actions.shape
        inverse_loss, forward_loss, errors = rollout_losses(icm, self.icm_inputs, rollout.states.flatten(),
                                                            torch.from_numpy(rollout.reached).flatten(),
                                                            rollout.actions.flatten())
        r_int = icm_cfg.eta * errors.detach().view(T, B)  # Eq. 6, the ICM as it was while acting
        rewards = combined_reward(rollout.rewards, r_int, icm_cfg.reward_clip)
        self._icm_flat_grad.zero_()
        icm_loss(inverse_loss, forward_loss, icm_cfg).backward()
        params = list(icm.parameters())
        grad_norm = float(_clip_grad_norm(params, icm_cfg.max_grad_norm))
        self.icm_optimizer.step([p.grad for p in params])
        return rewards, {"intrinsic_reward": float(r_int.mean()), "icm_inverse_loss": float(inverse_loss.detach()),
                         "icm_forward_loss": float(forward_loss.detach()), "icm_grad_norm": grad_norm}

    def relabel(self, rollout: Rollout):
        """MgCl's extra samples of a rollout as index arrays into it: ``(steps, envs, goal_slots, returns)``.

        Each relabelled sample is step ``steps[i]`` of environment ``envs[i]``, acted for
        another goal, with goal ``goal_slots[i]`` (an index into the goals) and return ``returns[i]``
        (:func:`mgvn.mgcl.relabel_for_goals`). With several scenes, an environment's rollout is
        relabelled only with the goals of its own scene.
        """
        acting_goals = self.goals[rollout.goal_slots.numpy()]
        dones = rollout.dones.numpy()
        slot_of = {int(g): k for k, g in enumerate(self.goals)}
        steps, envs, slots, returns = [], [], [], []
        for b in range(rollout.actions.shape[1]):
            goal_set = self.goals if self.env_scene is None else self.goals[self.env.goal_scene == self.env.scene_of_env[b]]
            for rl in relabel_for_goals(rollout.reached[:, b], acting_goals[:, b], dones[:, b], goal_set,
                                        self.cfg.gamma):
                steps.append(rl.steps)
                envs.append(np.full(len(rl.steps), b))
                slots.append(np.full(len(rl.steps), slot_of[rl.goal]))
                returns.append(rl.returns)
        if not steps:
            empty = torch.zeros(0, dtype=torch.long)
            return empty, empty, empty, torch.zeros(0)
        return tuple(torch.from_numpy(np.concatenate(x)) for x in (steps, envs, slots, returns))

    def apply_gradients(self, a3c_loss: torch.Tensor, invdm_loss: torch.Tensor | None = None) -> dict:
        """Backpropagate, clip, step the shared RMSProp; return the gradient norms before clipping.

        ``a3c_loss``: Eq. 2-4 per sample; ``invdm_loss``: Eq. 5 per pair, or None without InvDM.
        ``joint``: one loss ``a3c_loss + invdm_coef * invdm_loss``, clipped and stepped once.
        ``separate``: each loss's gradient clipped on its own and stepped with its own RMSProp
        statistics, the InvDM's step scaled by ``invdm_coef``: A3C's step is the one it would
        get without the InvDM.
        """
        cfg = self.cfg
        if invdm_loss is None or cfg.invdm_update == "joint":
            self._backward(a3c_loss if invdm_loss is None else a3c_loss + cfg.invdm_coef * invdm_loss)
            return {"grad_norm": self._clip_and_step(self.optimizer)}
        # DEVIATION: the paper adds Eq. 5 to the A3C loss. In the encoder and h_a, which both losses
        # train, the InvDM's gradient (weight 10) was 15-135 times A3C's over the first 20k frames
        # of the Bathroom with 4 goals (medians per 4k frames, results/diagnostics/gradients/): one
        # clip of their sum scaled A3C's part by 0.02-0.1, and with RMSProp statistics filled by the
        # InvDM, A3C's step there was 3-14% of the step it makes alone. Each loss is now clipped
        # and normalised on its own (book chapter 3; How we read the paper, read-separate-update).
        self._backward(a3c_loss, retain_graph=True)
        a3c_norm = self._clip_and_step(self.optimizer)
        self._backward(invdm_loss)
        return {"grad_norm": a3c_norm, "invdm_grad_norm": self._clip_and_step(self.invdm_optimizer)}

    @_timed("backward")
    def _backward(self, loss: torch.Tensor, retain_graph: bool = False) -> None:
        self._flat_grad.zero_()  # every parameter's .grad is a view into it
        loss.backward(retain_graph=retain_graph)

    @_timed("optimizer")
    def _clip_and_step(self, optimizer: SharedRMSprop) -> float:
        net, cfg = self.net, self.cfg
        if cfg.clip_per_part:
            grad_norm = clip_grad_norm_by_part(net, cfg.max_grad_norm)
        else:
            grad_norm = float(torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm))
        optimizer.step([p.grad for p in net.parameters()])  # detail 5: Hogwild on the shared model
        return grad_norm


def make_optimizers(cfg: A3CConfig, params: Sequence[torch.Tensor], square_avg: Sequence[torch.Tensor],
                    invdm_square_avg: Sequence[torch.Tensor] | None) -> tuple[SharedRMSprop, SharedRMSprop | None]:
    """The shared RMSProp of a learner, and the InvDM's own one (``invdm_square_avg``; None if not used).

    The InvDM's learning rate is ``invdm_coef * lr``: with statistics of its own, a weight on its
    loss would cancel in ``g / sqrt(v)``, so the weight sets the size of its step instead.
    """
    opt = SharedRMSprop(params, square_avg, cfg.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps, cfg.eps_inside_sqrt)
    invdm_opt = None
    if invdm_square_avg is not None:
        invdm_opt = SharedRMSprop(params, invdm_square_avg, cfg.lr * cfg.invdm_coef, cfg.rmsprop_alpha,
                                  cfg.rmsprop_eps, cfg.eps_inside_sqrt)
    return opt, invdm_opt


def make_icm(cfg: A3CConfig) -> tuple[ICM, list[torch.Tensor]] | tuple[None, None]:
    """The shared curiosity module of a ``method="icm"`` run and its RMSProp statistics; ``(None, None)`` otherwise.

    Seeded from ``cfg.seed`` after the policy network, so a run's ICM starts the same each time.
    """
    if not cfg.use_icm:
        return None, None
    icm = ICM(cfg.icm)
    flatten_parameters_(icm)
    return icm, SharedRMSprop.make_state(list(icm.parameters()))


def make_icm_optimizer(cfg: A3CConfig, params: Sequence[torch.Tensor], square_avg: Sequence[torch.Tensor]) -> SharedRMSprop:
    """The ICM's optimizer: RMSProp with the trainer's decay and epsilon at ``icm.lr``, its own statistics.

    ``params``: the shared ICM's parameters (the step is applied to them).
    """
    # DEVIATION: Pathak et al.'s code steps the ICM (and its policy) with Adam at 1e-4; here the ICM
    # gets the trainer's shared RMSProp at that learning rate, so its statistics are shared by the
    # workers as the policy's are (Hogwild). Both divide each parameter's step by the root of its
    # mean squared gradient; Adam adds momentum. (book: How we read the paper, read-icm-optimizer)
    return SharedRMSprop(params, square_avg, cfg.icm.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps, cfg.eps_inside_sqrt)


def icm_input_table(icm: ICM, obs_table: torch.Tensor, chunk: int = 512) -> torch.Tensor:
    """The ICM's input for every view, ``(N, 84, 84, 3) uint8 -> (N, C, 42, 42) float32``, a chunk at a time."""
    return torch.cat([icm.preprocess(obs_table[i:i + chunk]) for i in range(0, len(obs_table), chunk)])


def separate_invdm(cfg: A3CConfig) -> bool:
    """Whether the run keeps RMSProp statistics for the InvDM of its own (``invdm_update="separate"``)."""
    return cfg.use_invdm and cfg.invdm_update == "separate"


# ------------------------------------------------------------------ running learners

def _threads(cfg: A3CConfig) -> int:
    return threads_for(cfg.num_workers, cfg.threads_per_worker)


def _save_checkpoint(path: Path, net, square_avg, frames, curve, stats, cfg, learner_state=None,
                     wall_time_s: float = 0.0, invdm_square_avg=None, scene_curves=None, icm=None,
                     icm_square_avg=None) -> None:
    """Write a checkpoint atomically; ``wall_time_s`` is the training time of every sitting so far."""
    payload = {"model": net.state_dict(), "square_avg": [v.clone() for v in square_avg], "frames": int(frames),
               "curve": [int(x) for x in curve], "stats": json.dumps(stats), "config": json.dumps(dataclasses.asdict(cfg)),
               "learner": learner_state or {}, "wall_time_s": float(wall_time_s)}
    if invdm_square_avg is not None:
        payload["invdm_square_avg"] = [v.clone() for v in invdm_square_avg]
    if scene_curves is not None:
        payload["scene_curves"] = [[int(x) for x in c] for c in scene_curves]
    if icm is not None:
        payload["icm_model"] = icm.state_dict()
        payload["icm_square_avg"] = [v.clone() for v in icm_square_avg]
    save_checkpoint(path, payload)  # atomic (mgvn.runs)


def _prepare(cfg: A3CConfig, scene):
    cfg.validate(check_scene=scene is None)
    if cfg.scenes is not None:
        return _prepare_scene_set(cfg, scene)
    scene = scene if scene is not None else load_scene(cfg.scene, cfg.scene_seed)
    if cfg.goals is None and cfg.num_goals > len(scene.goal_candidates):
        raise ValueError(f"num_goals={cfg.num_goals} exceeds the {len(scene.goal_candidates)} goal candidates of {scene.name}")
    goals = resolve_goals(scene, cfg.goals, cfg.num_goals, cfg.goal_seed)
    check_memory(training_bytes(cfg, scene.num_states),
                 f"{cfg.num_workers} worker(s) x {cfg.envs_per_worker} environments, {cfg.total_frames} frames",
                 "use fewer environments per worker or workers")  # before any process starts
    return scene, goals


def _prepare_scene_set(cfg: A3CConfig, scenes) -> tuple[SceneSet, np.ndarray]:
    """The scenes of ``cfg.scenes`` as one :class:`SceneSet`, and every scene's goals in global ids, scene after scene."""
    if scenes is None:
        scenes = [load_scene(name, cfg.scene_seed) for name in cfg.scenes]
    if isinstance(scenes, SceneGraph):
        raise TypeError(f"cfg.scenes names {len(cfg.scenes)} scenes: pass one SceneGraph per scene (a list), not one")
    scene_set = scenes if isinstance(scenes, SceneSet) else SceneSet(scenes)
    if scene_set.num_scenes != len(cfg.scenes):
        raise ValueError(f"cfg.scenes names {len(cfg.scenes)} scenes, {scene_set.num_scenes} were passed")
    goals = []
    for k, sc in enumerate(scene_set.scenes):
        if cfg.num_goals > len(sc.goal_candidates):
            raise ValueError(f"num_goals={cfg.num_goals} exceeds the {len(sc.goal_candidates)} goal candidates of {sc.name}")
        goals.append(scene_set.global_ids(k, resolve_goals(sc, None, cfg.num_goals, cfg.goal_seed)))
    check_memory(training_bytes(cfg, scene_set.num_states),
                 f"{cfg.num_workers} worker(s) x {cfg.envs_per_worker} environments, {cfg.total_frames} frames",
                 "use fewer environments per worker or workers")
    return scene_set, np.concatenate(goals)


# What mgvn did before these configuration fields were added (read from older checkpoints).
_BEFORE_FIELD_EXISTED = {"init": "pytorch", "clip_per_part": False, "invdm_update": "joint",
                         "icm": dataclasses.asdict(ICMConfig())}


def train(cfg: A3CConfig, checkpoint: str | Path | None = None, progress: bool = True,
          scene: SceneGraph | Sequence[SceneGraph] | SceneSet | None = None, callback=None) -> TrainResult:
    """Train ``cfg.method`` on ``cfg.scene`` (or ``cfg.scenes``); resume from ``checkpoint`` if it exists.

    ``scene``: the prebuilt scene (its name is then a label), or, with ``cfg.scenes``, one
    prebuilt scene per name of ``cfg.scenes`` (a sequence, or a :class:`~mgvn.envs.SceneSet`).

    ``progress`` (on by default) draws a progress bar: a widget in Jupyter, text in
    a terminal; ``MGVN_PROGRESS=0`` in the environment turns it off (the book build
    does so).

    With ``cfg.num_workers == 1`` the learner runs in this process and the run
    is bit-reproducible for a fixed seed (also across a resume) when it is started with
    the same number of torch threads set (the orthogonal initialisation, computed before
    the learner sets its own threads, rounds differently with another number). With more,
    workers are separate processes updating one shared model asynchronously
    (A3C; not bit-reproducible).

    ``callback(frames, stats, net)``, if given, is called in this process after
    every update (asynchronous: as the workers' statistics arrive) with the
    frames so far, that update's statistics and the shared network. It must not
    modify the network.
    """
    scene, goals = _prepare(cfg, scene)
    torch.manual_seed(cfg.seed)
    net = MultigoalNet(init=cfg.init, branches=cfg.num_branches)
    flatten_parameters_(net)  # the shared model as one tensor (mgvn.flatparams)
    square_avg = SharedRMSprop.make_state(list(net.parameters()))
    invdm_square_avg = SharedRMSprop.make_state(list(net.parameters())) if separate_invdm(cfg) else None
    icm, icm_square_avg = make_icm(cfg)
    frames, curve, learner_state, stats = 0, [], None, {"relabelled": 0, "episodes": 0}
    scene_curves = [[] for _ in range(scene.num_scenes)] if isinstance(scene, SceneSet) else None
    prior_wall = 0.0
    ckpt = Path(checkpoint) if checkpoint else None
    if ckpt is not None and ckpt.exists():
        d = load_checkpoint(ckpt)
        # what only sets the length, the checkpoint interval or the speed may change on a resume
        ignored = {"total_frames", "checkpoint_every", "threads_per_worker"}
        ignored |= set(INVDM_ONLY_FIELDS) if not cfg.use_invdm else set()  # they change nothing without InvDM
        ignored |= {"icm"} if not cfg.use_icm else set()
        # a field added after the checkpoint was written takes the value that matches what the
        # code did before it existed
        diff = config_changes(json.loads(d["config"]), cfg, ignored, _BEFORE_FIELD_EXISTED)
        if diff:
            raise ValueError(f"checkpoint {ckpt} was written by a different configuration (differs in {diff})")
        net.load_state_dict(d["model"])
        for v, s in zip(square_avg, d["square_avg"]):
            v.copy_(s)
        if invdm_square_avg is not None:  # written by a run of the same configuration, so present
            for v, s in zip(invdm_square_avg, d["invdm_square_avg"]):
                v.copy_(s)
        if icm is not None:
            icm.load_state_dict(d["icm_model"])
            for v, s in zip(icm_square_avg, d["icm_square_avg"]):
                v.copy_(s)
        frames, curve, stats = d["frames"], list(d["curve"]), json.loads(d["stats"])
        if scene_curves is not None:
            scene_curves = [list(c) for c in d["scene_curves"]]
        learner_state = d["learner"] or None
        prior_wall = float(d.get("wall_time_s", 0.0))  # the sittings before this one
    if ckpt is not None:
        ckpt.parent.mkdir(parents=True, exist_ok=True)
    net.share_memory()
    if icm is not None:
        icm.share_memory()
    icm_state = None if icm is None else (icm, icm_square_avg)
    obs_table = observation_tensor(scene)
    start_time = time.time()

    def elapsed() -> float:  # training wall time summed over every sitting of this run
        return prior_wall + time.time() - start_time

    bar = Progress(cfg.total_frames, frames, progress, f"{cfg.method} {scene.name} {len(goals)} goals")
    try:
        if cfg.num_workers == 1:
            frames = _run_sync(cfg, scene, obs_table, goals, net, square_avg, invdm_square_avg, frames, curve, stats,
                               learner_state, ckpt, bar, callback, elapsed, scene_curves, icm_state)
        else:
            frames = _run_async(cfg, scene, obs_table, goals, net, square_avg, invdm_square_avg, frames, curve, stats,
                                ckpt, bar, callback, elapsed, scene_curves, icm_state)
    finally:
        bar.close()
    per_scene = None
    if scene_curves is not None:  # every scene's curve as long as the overall one
        per_scene = np.array([c + [0] * (len(curve) - len(c)) for c in scene_curves], dtype=np.int64)
    return TrainResult(cfg, net, goals, np.array(curve, dtype=np.int64), frames, elapsed(), stats,
                       scene if isinstance(scene, SceneSet) else None, per_scene, {} if icm is None else {"icm": icm})


_record = record_episodes  # mgvn.runs
_Progress = Progress  # the name tests and older code use


def _record_scenes(scene_curves: list[list[int]] | None, frames_after: int, s: dict) -> None:
    """:func:`_record` for each scene's curve (several scenes): its environments' episodes."""
    if scene_curves is not None:
        for c, episodes in zip(scene_curves, s["episodes_per_scene"]):
            _record(c, frames_after, episodes)


def _accumulate(stats: dict, s: dict) -> None:
    stats["relabelled"] = stats.get("relabelled", 0) + s["relabelled"]
    stats["episodes"] = stats.get("episodes", 0) + s["episodes"]
    if "invdm_acc" in s and not math.isnan(s["invdm_acc"]):
        stats["invdm_acc"] = 0.98 * stats.get("invdm_acc", s["invdm_acc"]) + 0.02 * s["invdm_acc"]
    for k in ("loss", "entropy", "value_loss", "intrinsic_reward", "icm_inverse_loss", "icm_forward_loss"):
        if k in s:  # the ICM's only with method "icm"
            stats[k] = s[k]


def _run_sync(cfg, scene, obs_table, goals, net, square_avg, invdm_square_avg, frames, curve, stats, learner_state,
              ckpt, bar, callback=None, elapsed=lambda: 0.0, scene_curves=None, icm_state=None) -> int:
    torch.set_num_threads(_threads(cfg))
    opt, invdm_opt = make_optimizers(cfg, list(net.parameters()), square_avg, invdm_square_avg)
    icm, icm_square_avg = icm_state or (None, None)
    icm_opt = None if icm is None else make_icm_optimizer(cfg, list(icm.parameters()), icm_square_avg)
    learner = Learner(cfg, 0, scene, obs_table, goals, net, opt, invdm_optimizer=invdm_opt, shared_icm=icm,
                      icm_optimizer=icm_opt)
    if learner_state:
        learner.load_state_dict(learner_state)
    next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    while frames < cfg.total_frames:
        s = learner.rollout_and_update()
        frames += s["frames"]
        _record(curve, frames, s["episodes"])
        _record_scenes(scene_curves, frames, s)
        _accumulate(stats, s)
        bar.update(s["frames"], curve)
        if callback is not None:
            callback(frames, s, net)
        if ckpt is not None and (frames >= next_ckpt or frames >= cfg.total_frames):
            _save_checkpoint(ckpt, net, square_avg, frames, curve, stats, cfg, learner.state_dict(), elapsed(),
                             invdm_square_avg, scene_curves, icm, icm_square_avg)
            next_ckpt += cfg.checkpoint_every
    return frames


def _worker_main(rank, cfg, tables, obs_table, inputs, goals, shared_params, shared_square_avg, shared_invdm_square_avg,
                 counter, stop, q, parent_pid=None, shared_icm=None):
    """Entry point of an asynchronous actor-learner process.

    It stops by itself when the training process is gone (killed, say): an orphaned
    worker would otherwise train a model nobody saves until the frame budget is spent.
    """
    try:
        torch.set_num_threads(_threads(cfg))
        scene = _scene_from_tables(tables, obs_table.numpy())  # observations stay in shared memory
        net = MultigoalNet(init="pytorch", branches=cfg.num_branches)  # its values are replaced by the shared model's
        flatten_parameters_(net, storage=shared_params)  # the shared model, rebuilt on its shared tensor
        params = list(net.parameters())
        invdm_square_avg = None if shared_invdm_square_avg is None else views_like(shared_invdm_square_avg, params)
        opt, invdm_opt = make_optimizers(cfg, params, views_like(shared_square_avg, params), invdm_square_avg)
        icm = icm_opt = icm_inputs = None
        if shared_icm is not None:  # (flat parameters, flat RMSProp statistics, input table), all shared
            icm_params, icm_square_avg, icm_inputs = shared_icm
            icm = ICM(cfg.icm)
            flatten_parameters_(icm, storage=icm_params)
            icm_opt = make_icm_optimizer(cfg, list(icm.parameters()), views_like(icm_square_avg, list(icm.parameters())))
        learner = Learner(cfg, rank, scene, obs_table, goals, net, opt, inputs=inputs, invdm_optimizer=invdm_opt,
                          shared_icm=icm, icm_optimizer=icm_opt, icm_inputs=icm_inputs)
        batch = []
        while not stop.is_set():
            if parent_pid is not None and os.getppid() != parent_pid:
                return  # the trainer died: nobody reads the queue any more
            with counter.get_lock():
                if counter.value >= cfg.total_frames:
                    break
            s = learner.rollout_and_update()
            with counter.get_lock():
                counter.value += s["frames"]
                s["frames_after"] = counter.value
            batch.append(s)
            if len(batch) >= 8:
                q.put(("stats", rank, batch))
                batch = []
        if batch:
            q.put(("stats", rank, batch))
        q.put(("done", rank, None))
    except BaseException:  # reported to the parent, which stops the run with this error
        q.put(("error", rank, traceback.format_exc()))


def _run_async(cfg, scene, obs_table, goals, net, square_avg, invdm_square_avg, frames, curve, stats, ckpt, bar,
               callback=None, elapsed=lambda: 0.0, scene_curves=None, icm_state=None) -> int:
    ctx = mp.get_context("spawn")
    obs_table.share_memory_()
    inputs = Encoder.preprocess(obs_table).share_memory_()  # the encoder's input table, once for all workers
    shared_params, shared_square_avg = as_flat(list(net.parameters())), as_flat(square_avg)
    shared_invdm_square_avg = None if invdm_square_avg is None else as_flat(invdm_square_avg)
    icm, icm_square_avg = icm_state or (None, None)
    shared_icm = None
    if icm is not None:
        shared_icm = (as_flat(list(icm.parameters())), as_flat(icm_square_avg),
                      icm_input_table(icm, obs_table).share_memory_())
    counter = ctx.Value("q", frames)
    stop = ctx.Event()
    q = ctx.Queue()
    tables = _scene_tables(scene)
    procs = [ctx.Process(target=_worker_main, args=(r, cfg, tables, obs_table, inputs, goals, shared_params, shared_square_avg,
                                                             shared_invdm_square_avg, counter, stop, q, os.getpid(),
                                                             shared_icm),
                         daemon=True) for r in range(cfg.num_workers)]
    for p in procs:
        p.start()
    finished = set()
    next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    try:
        while len(finished) < len(procs):
            try:
                kind, rank, payload = q.get(timeout=1.0)
            except queue_mod.Empty:
                kind, rank, payload = "idle", -1, None
            for r, p in enumerate(procs):  # checked every time: another worker's messages must not hide a death
                silent_exit = kind == "idle" and p.exitcode == 0  # gone, and nothing left in the queue
                if r not in finished and p.exitcode is not None and (p.exitcode != 0 or silent_exit):
                    raise RuntimeError(
                        f"A3C worker {r} died with exit code {p.exitcode} and no report (workers are spawned: "
                        "a script that starts training needs an `if __name__ == '__main__':` guard)")
            if kind == "idle":
                continue
            if kind == "error":
                raise RuntimeError(f"A3C worker {rank} failed:\n{payload}")
            if kind == "done":
                finished.add(rank)
                continue
            for s in payload:
                _record(curve, s["frames_after"], s["episodes"])
                _record_scenes(scene_curves, s["frames_after"], s)
                _accumulate(stats, s)
                bar.update(s["frames"], curve)
                frames = max(frames, s["frames_after"])
                if callback is not None:
                    callback(frames, s, net)
            if ckpt is not None and frames >= next_ckpt:
                _save_checkpoint(ckpt, net, square_avg, frames, curve, stats, cfg, wall_time_s=elapsed(),
                                 invdm_square_avg=invdm_square_avg, scene_curves=scene_curves, icm=icm,
                                 icm_square_avg=icm_square_avg)
                next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    finally:
        stop.set()
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join()
    if ckpt is not None:
        _save_checkpoint(ckpt, net, square_avg, frames, curve, stats, cfg, wall_time_s=elapsed(),
                         invdm_square_avg=invdm_square_avg, scene_curves=scene_curves, icm=icm,
                         icm_square_avg=icm_square_avg)
    return frames
