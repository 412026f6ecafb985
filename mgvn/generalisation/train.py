"""Training the scene-generalisation model (Sec. IV, Fig. 3) in many rooms, and testing it in unseen ones (Fig. 8).

One learner steps ``envs`` environments spread over the training rooms (environment ``e``
in room ``e % rooms``, :class:`~mgvn.envs.MultiSceneNavigation`), reads each view as its
frozen feature row (:func:`mgvn.features.scene_features`), and per rollout of ``t_max``
steps:

1. acts with :meth:`GeneralisationNet.step` (no gradients), labelling every step's state
   with its loop-closure class from the episode's own memory (:class:`LoopClosureTracker`);
2. runs the rollout again with gradients (:meth:`GeneralisationNet.unroll`), the n-step
   returns (Eq. 1) and the A3C loss (Eq. 2-4): one RMSProp step;
3. then the auxiliary losses of the model: ``L_b`` (Eq. 6) on the rollout's loop labels,
   ``L_c`` (Eq. 7) on pairs of states of each environment's current episode, ``L_InvDM``
   (Eq. 5) on the rollout's consecutive views: a second RMSProp step with statistics of
   its own (the "alternate" update, :data:`AUX_UPDATES`).

:func:`train` runs these equations batched (the default, :data:`IMPLEMENTATIONS`): the targets' half of
the first pair layer once per rollout for every target, every layer but the LSTMs' recurrences once
over the rollout's ``T * B`` rows (:meth:`GeneralisationNet.unroll_batched`), the loop labels from one
table (:class:`EpisodeBuffer`), and parameters, statistics and gradients each one flat tensor
(:class:`FlatGradients`). ``implementation="stepwise"`` is the same learner step by step, as the stored
Fig. 8 grid ran it; the two differ in the order of float sums only (``benchmarks/bench_gen_learner.py``).

The rooms (:func:`training_rooms`, :func:`held_out_rooms`) and the test metric, the success rate
of episodes from random starts capped at :data:`TEST_MAX_STEPS` actions, are Fig. 8's
(Sec. V-D).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ..a3c import A3CConfig, SharedRMSprop, a3c_losses, n_step_returns, sample_rows
from ..envs import MultiSceneNavigation, SceneSet
from ..evaluation import RandomPolicy, ShortestPathPolicy, evaluate_episodes
from ..features import BACKBONES, scene_features
from ..flatparams import flatten_parameters_, views_like
from ..invdm import invdm_batch, invdm_loss
from ..mgcl import relabel_for_goals
from ..runs import Progress, TrainResult, resume_from, record_episodes, save_checkpoint, threads_for
from ..scenes.graph import SceneGraph, load_scene
from ..scenes.spec import CATEGORIES
from .loop_closure import LoopClosureTable, LoopClosureTracker, class_weights, loop_closure_loss
from .matching import matching_loss, sample_matching_pairs
from .net import VARIANTS, GeneralisationNet, Inputs, build_variant

# The five models of Fig. 8 as run methods (prefixed: "a3c" alone is the multigoal A3C of Fig. 6).
METHODS = {f"gen-{v}": v for v in VARIANTS}
FIG8_ROOM_COUNTS = (4, 8, 12, 16)  # Sec. V-D
GOALS_PER_ROOM = 5  # Sec. V-D: "five targets"
TEST_ROOM_SEED = 100  # test rooms are generator seed 100 of each category; training rooms use seeds 0..3
# INTERPRETATION (Sec. V-D): the paper states no episode cap for its success rate, only that the random
# walk succeeds in about 14%. The cap is the multiple of 25 actions at which the random walk comes
# closest to that on the test episodes (the held-out rooms' five targets, 200 episodes per target):
# 150 actions, 13.4% (22.5, 12.6, 10.0 and 8.6% by room); 125 gave 11.8%, 175 15.1%
# (book: How we read the paper, read-test-cap).
TEST_MAX_STEPS = 150
AUX_UPDATES = ("alternate", "joint")
IMPLEMENTATIONS = ("batched", "stepwise")
"""How :func:`train` runs the same equations: ``batched`` (:func:`_rollout_batched`, :func:`update_batched`)
or ``stepwise``, layer by layer and step by step (:func:`_rollout`, :func:`update`; the learner the stored
Fig. 8 grid ran)."""

_A3C = A3CConfig()


def room_name(category: str, seed: int) -> str:
    return f"{category}-{seed}"


def parse_room(name: str) -> tuple[str, int]:
    """``"Kitchen-3" -> ("Kitchen", 3)``; a clear error for anything else."""
    category, _, seed = str(name).rpartition("-")
    if category not in CATEGORIES or not seed.isdigit():
        raise ValueError(f"a room is '<category>-<seed>' with category one of {', '.join(CATEGORIES)}, got {name!r}")
    return category, int(seed)


def load_room(name: str) -> SceneGraph:
    return load_scene(*parse_room(name))


def training_rooms(n: int) -> tuple[str, ...]:
    """The first ``n`` training rooms, seed after seed, the four categories within a seed.

    4 rooms are seed 0 of each category (the rooms of Fig. 6), 8 add seed 1, and so on:
    each larger training set holds the smaller ones.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of training rooms must be a positive integer, got {n!r}")
    if n > 4 * TEST_ROOM_SEED:
        raise ValueError(f"at most {4 * TEST_ROOM_SEED} training rooms (seeds below the test rooms' {TEST_ROOM_SEED})")
    return tuple(room_name(CATEGORIES[i % 4], i // 4) for i in range(n))


def held_out_rooms() -> tuple[str, ...]:
    """Fig. 8's four test rooms, one per category, never in any training set (:func:`training_rooms`)."""
    return tuple(room_name(c, TEST_ROOM_SEED) for c in CATEGORIES)


def room_goals(scene: SceneGraph, num_goals: int = GOALS_PER_ROOM, goal_seed: int = 0) -> np.ndarray:
    return scene.choose_goals(num_goals, goal_seed)


@dataclasses.dataclass(frozen=True)
class GeneralisationConfig:
    """Everything that defines a run of one of Fig. 8's models; the A3C settings are :class:`A3CConfig`'s."""

    method: str = "gen-a3c+loop+mapper"
    """One of :data:`METHODS`: ``gen-`` and a model of Fig. 8 (:data:`~.net.VARIANTS`)."""
    rooms: int = 4
    """Training rooms: the first ``rooms`` of :func:`training_rooms` (Fig. 8: 4, 8, 12, 16)."""
    num_goals: int = GOALS_PER_ROOM
    """Targets per room (Sec. V-D: five)."""
    goal_seed: int = 0
    """Seed of each room's choice of targets."""
    backbone: str = "efficientnet-lite0"
    """The frozen feature extractor (:data:`mgvn.features.BACKBONES`)."""
    total_frames: int = 200_000
    """Environment frames over all environments."""
    envs: int = 16
    """Environments stepped at once, spread over the rooms."""
    t_max: int = _A3C.t_max
    gamma: float = _A3C.gamma
    ent_coef: float = _A3C.ent_coef
    value_coef: float = _A3C.value_coef
    lr: float = _A3C.lr
    """Learning rate of the A3C step; the auxiliary step's is ``aux_lr_scale * lr``."""
    rmsprop_alpha: float = _A3C.rmsprop_alpha
    rmsprop_eps: float = _A3C.rmsprop_eps
    max_grad_norm: float = _A3C.max_grad_norm
    """Each step's gradient is clipped to this norm."""
    aux_update: str = "alternate"
    """``alternate``: the A3C step, then the auxiliary step with RMSProp statistics of its own; ``joint``: one
    step on the sum of the losses."""
    aux_lr_scale: float = 1.0
    """The auxiliary losses' weight: their step's learning rate (``alternate``) or their factor (``joint``)."""
    loop_class_weights: bool = False
    """Weight L_b's classes by inverse frequency in each rollout (the paper: plain cross-entropy)."""
    matching_pairs: int = 4
    """State pairs drawn per environment per rollout from its current episode for L_c."""
    max_episode_steps: int = 5000
    """Training episodes are cut here (as in Fig. 6)."""
    # DEVIATION (Sec. V-D names A3C and the auxiliary modules only): MgCl in a Fig. 8 model, off by default.
    # Within this machine's frames the plain models meet each target too rarely to learn their training
    # rooms (results/pilot-fig8-learning/); relabelling multiplies those reward events, as it made
    # Fig. 6's 4-goal cells learnable (book: How we read the paper, read-fig8-mgcl).
    mgcl: bool = False
    """Multigoal co-learning (Sec. III-D) in the training rooms: every arrival at another target of the
    environment's room adds that target's relabelled samples to the A3C loss (:func:`mgcl_samples`)."""
    test_episodes_per_goal: int = 20
    """Episodes per target of each test room for the success rate."""
    seed: int = 0
    checkpoint_every: int = 50_000
    """Frames between checkpoints (0: none)."""
    threads_per_worker: int = 0
    """torch threads (0: all cores); speed only."""
    num_workers: int = 1
    """One synchronous learner (see :func:`train`)."""

    # the runner's naming reads these
    scene_seed: int = 0
    multibranch: bool = False

    @property
    def model(self) -> str:
        return METHODS.get(self.method, self.method)

    @property
    def scenes(self) -> tuple[str, ...]:
        """The training rooms' names (the runner evaluates the trained agent in each)."""
        return training_rooms(self.rooms)

    def validate(self) -> "GeneralisationConfig":
        problems = []
        if self.method not in METHODS:
            problems.append(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.backbone not in BACKBONES:
            problems.append(f"backbone must be one of {', '.join(BACKBONES)}, got {self.backbone!r}")
        if self.aux_update not in AUX_UPDATES:
            problems.append(f"aux_update must be one of {', '.join(AUX_UPDATES)}, got {self.aux_update!r}")
        for name in ("rooms", "num_goals", "total_frames", "envs", "t_max", "matching_pairs", "max_episode_steps",
                     "test_episodes_per_goal"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                problems.append(f"{name} must be a positive integer, got {v!r}")
        if self.num_workers != 1:
            problems.append("the generalisation learner is synchronous: num_workers must be 1")
        for name in ("lr", "max_grad_norm", "aux_lr_scale"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be positive, got {getattr(self, name)!r}")
        if isinstance(self.rooms, int) and isinstance(self.envs, int) and self.envs < self.rooms:
            problems.append(f"envs ({self.envs}) must be at least rooms ({self.rooms}): every room needs an environment")
        if problems:
            raise ValueError("invalid GeneralisationConfig: " + "; ".join(problems))
        return self


# ------------------------------------------------------------------ the tables

def room_set(cfg: GeneralisationConfig, rooms: Sequence[SceneGraph] | None = None
             ) -> tuple[SceneSet, torch.Tensor, list[np.ndarray]]:
    """The training rooms as one :class:`SceneSet`, their features ``(N, D)`` in its global ids, each room's goals.

    ``rooms``: prebuilt rooms in place of ``cfg``'s (their names label them).
    """
    rooms = [load_room(n) for n in cfg.scenes] if rooms is None else list(rooms)
    scene_set = SceneSet(rooms)
    feats = torch.from_numpy(np.concatenate([scene_features(r, cfg.backbone) for r in rooms]))
    goals = [room_goals(r, cfg.num_goals, cfg.goal_seed) for r in rooms]
    return scene_set, feats, goals


def run_name(cfg: GeneralisationConfig) -> str:
    """``rooms4_5goals_gen-a3c+loop+mapper_seed0``: the grid runner's name of the run (``..._mgcl_seed0`` with MgCl)."""
    return f"rooms{cfg.rooms}_{cfg.num_goals}goals_{cfg.method}{'_mgcl' if cfg.mgcl else ''}_seed{cfg.seed}"


def identity_without_unused_fields(identity: dict) -> dict:
    """A run's identity (:func:`mgvn.runner.run_identity`) without ``mgcl`` where it is off: the runs stored
    before the field existed keep their identity."""
    return {k: v for k, v in identity.items() if not (k == "mgcl" and not v)}


def held_out_eval(result: TrainResult) -> dict:
    """:func:`held_out_success` of a finished run with its configuration's targets and episodes (the runner's hook),
    with the test's controls (:func:`~.controls.evaluate_controls`) in the training rooms and the held-out ones
    under ``"controls"``: what a held-out "gain" must exceed before it counts as the target's doing."""
    from .controls import evaluate_controls

    cfg = result.config
    out = held_out_success(result.net, num_goals=cfg.num_goals, goal_seed=cfg.goal_seed,
                           episodes_per_goal=cfg.test_episodes_per_goal)
    out["controls"] = evaluate_controls(result.net, result.scene_set.scenes, out["rooms"], num_goals=cfg.num_goals,
                                        goal_seed=cfg.goal_seed, episodes_per_goal=cfg.test_episodes_per_goal)
    return out


def network(cfg: GeneralisationConfig) -> GeneralisationNet:
    net = build_variant(cfg.model, feature_dim=BACKBONES[cfg.backbone].dim)
    net.backbone = cfg.backbone
    return net


# ------------------------------------------------------------------ one rollout and its two updates

class Episodes:
    """Each environment's states of its current episode (for L_c) and its loop labels (for L_b)."""

    def __init__(self, batch: int):
        self.states: list[list[int]] = [[] for _ in range(batch)]
        self.loop = LoopClosureTracker(batch)

    def step(self, states: np.ndarray, starts: np.ndarray) -> np.ndarray:
        for b in np.flatnonzero(starts):
            self.states[b] = []
        for b, s in enumerate(states):
            self.states[b].append(int(s))
        return self.loop.step(states, starts)


def _rollout(net, env, feats, goals_global, state, prev_action, starts, episodes, gen, cfg):
    """``t_max`` steps of every environment without gradients: the index arrays of the rollout."""
    T, B = cfg.t_max, cfg.envs
    states = torch.empty(T, B, dtype=torch.long)
    goal_states, actions, prev_actions = (torch.empty(T, B, dtype=torch.long) for _ in range(3))
    rewards, dones, reset = torch.empty(T, B), torch.empty(T, B, dtype=torch.bool), torch.empty(T, B, dtype=torch.bool)
    loop_labels = torch.empty(T, B, dtype=torch.long)
    reached = 0
    per_room = np.zeros(env.scene_set.num_scenes, np.int64)
    start_state = state
    with torch.no_grad():
        for t in range(T):
            states[t], reset[t] = torch.from_numpy(env.state), starts
            goal_states[t] = torch.from_numpy(goals_global[env.goal_index])
            prev_actions[t] = prev_action
            loop_labels[t] = torch.from_numpy(episodes.step(env.state, starts.numpy()))
            logits, _, _, state = net.step(feats[states[t]], feats[goal_states[t]], prev_action, state, starts)
            actions[t] = torch.multinomial(F.softmax(logits, -1), 1, generator=gen).squeeze(-1)
            step = env.step(actions[t].numpy())
            dones[t] = torch.from_numpy(step.terminated | step.truncated)
            rewards[t] = torch.from_numpy(step.reward)
            reached += int(step.terminated.sum())
            per_room += np.bincount(env.scene_of_env[step.terminated], minlength=len(per_room))
            prev_action, starts = actions[t], dones[t].clone()
        _, bootstrap, _, _ = net.step(feats[torch.from_numpy(env.state)],
                                      feats[torch.from_numpy(goals_global[env.goal_index])], prev_action, state, starts)
    return dict(states=states, goals=goal_states, actions=actions, prev_actions=prev_actions, rewards=rewards,
                dones=dones, reset=reset, loop_labels=loop_labels, bootstrap=bootstrap, start_state=start_state,
                reached=reached, per_room=per_room), state, prev_action, starts


def _aux_loss(net, cfg, r, loop_logits, feats, episodes, rng):
    """The model's auxiliary losses (Eq. 5-7) on one rollout, summed; and their statistics."""
    losses, stats = [], {}
    if net.loop is not None:  # Eq. 6 on every step of the rollout
        labels = r["loop_labels"]
        w = class_weights(labels) if cfg.loop_class_weights else None
        lb, acc, _ = loop_closure_loss(loop_logits, labels, class_weights=w)
        losses.append(lb)
        stats.update(loop_loss=float(lb.detach()), loop_acc=acc)
    if net.matcher is not None:  # Eq. 7 on pairs of each environment's current episode
        a, b, lab = zip(*(sample_matching_pairs(s, cfg.matching_pairs, rng) for s in episodes.states if len(s)))
        a, b, lab = (torch.from_numpy(np.concatenate(x)) for x in (a, b, lab))
        lc, acc = matching_loss(net.matching_logits(feats[a], feats[b]), lab)
        losses.append(lc)
        stats.update(matching_loss=float(lc.detach()), matching_acc=acc)
    if net.action_predictor is not None:  # Eq. 5 on the rollout's consecutive views (row 0 pairs with none)
        f = feats[r["states"]]
        B = f.shape[1]
        before, after, labels, valid = invdm_batch(f, r["actions"], r["dones"], None, torch.zeros(B, dtype=torch.long),
                                                   torch.ones(B, dtype=torch.bool))
        li, acc, _ = invdm_loss(net.invdm_logits(before, after), labels, valid)
        losses.append(li)
        stats.update(invdm_loss=float(li.detach()), invdm_acc=acc)
    return (sum(losses) if losses else None), stats


def _clipped_grads(loss: torch.Tensor, params: list, max_norm: float, retain_graph: bool = False):
    """``loss``'s gradients (None for parameters it does not reach), clipped together to ``max_norm``; and their norm."""
    grads = torch.autograd.grad(loss, params, retain_graph=retain_graph, allow_unused=True)
    present = [g for g in grads if g is not None]
    norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in present])) if present else 0.0
    scale = min(1.0, max_norm / (float(norm) + 1e-6))
    if scale < 1.0:
        for g in present:
            g.mul_(scale)
    return list(grads), float(norm)


def update(net, cfg, r, feats, episodes, optimizers, rng) -> dict:
    """The A3C loss (Eq. 1-4) and the auxiliary losses of one rollout ``r``, stepped as ``cfg.aux_update`` says."""
    logits, values, loop_logits, _ = net.unroll(feats[r["states"]], feats[r["goals"]], r["prev_actions"],
                                                r["start_state"], r["reset"])
    return _step(net, cfg, r, logits, values, loop_logits, feats, episodes, optimizers, rng)


def _step(net, cfg, r, logits, values, loop_logits, feats, episodes, optimizers, rng, clips=None,
          relabelled=None) -> dict:
    """The losses of one rollout from the network's outputs over it, and the RMSProp step(s).

    ``clips``: the A3C (or joint) and the auxiliary gradients' :func:`_clipped_grads` (default) or
    :meth:`FlatGradients.clipped`. ``relabelled``: MgCl's samples ``(logits (n, 3), values (n,), actions (n,),
    returns (n,))``, whose A3C terms are added to the rollout's (as :meth:`mgvn.a3c.Learner.rollout_and_update`).
    """
    clip_a3c, clip_aux = clips or (_clipped_grads, _clipped_grads)
    returns = n_step_returns(r["rewards"], r["dones"], r["bootstrap"], cfg.gamma)  # Eq. 1
    pl, vl, en = a3c_losses(logits, values, r["actions"], returns)  # Eq. 2-4
    n = r["actions"].numel()
    n_relabelled = 0
    if relabelled is not None:
        rpl, rvl, ren = a3c_losses(*relabelled)
        pl, vl, en, n_relabelled = pl + rpl, vl + rvl, en + ren, len(relabelled[3])
    a3c = (pl + cfg.value_coef * vl - cfg.ent_coef * en) / n
    aux, stats = _aux_loss(net, cfg, r, loop_logits, feats, episodes, rng)
    params = list(net.parameters())
    # INTERPRETATION (Sec. IV-A): "the parameters are updated alternately" by the A3C loss and the
    # auxiliary losses: per rollout one RMSProp step on each, both gradients taken at the same weights,
    # each clipped on its own and normalised by statistics of its own (as mgvn's InvDM update,
    # read-separate-update); "joint" sums them into one step instead
    # (book: How we read the paper, read-alternate-update).
    if aux is None or cfg.aux_update == "joint":
        grads, stats["grad_norm"] = clip_a3c(a3c if aux is None else a3c + cfg.aux_lr_scale * aux, params,
                                             cfg.max_grad_norm)
        optimizers[0].step(grads)
    else:
        grads, stats["grad_norm"] = clip_a3c(a3c, params, cfg.max_grad_norm, retain_graph=True)
        aux_grads, stats["aux_grad_norm"] = clip_aux(aux, params, cfg.max_grad_norm)
        optimizers[0].step(grads)
        optimizers[1].step(aux_grads)
    stats.update(loss=float(a3c.detach()), policy_loss=float(pl.detach()) / n, value_loss=float(vl.detach()) / n,
                 entropy=float(en.detach()) / n)
    if cfg.mgcl:
        stats["relabelled"] = n_relabelled
    return stats


# ------------------------------------------------------------------ the same rollout and update, batched

class EpisodeBuffer:
    """:class:`Episodes` in arrays: ``states: (B, capacity)`` of each current episode, its ``length: (B,)``,
    and the loop labels from a :class:`LoopClosureTable` over ``num_states`` state ids."""

    def __init__(self, batch: int, num_states: int, capacity: int = 1024):
        self.buf = np.zeros((batch, capacity), dtype=np.int64)
        self.length = np.zeros(batch, dtype=np.int64)
        self.loop = LoopClosureTable(batch, num_states)
        self._rows = np.arange(batch)

    def step(self, states: np.ndarray, starts: np.ndarray) -> np.ndarray:
        self.length[starts] = 0
        if self.length.max() >= self.buf.shape[1]:
            self.buf = np.concatenate([self.buf, np.zeros_like(self.buf)], axis=1)
        self.buf[self._rows, self.length] = states
        self.length += 1
        return self.loop.step(states, starts)

    @property
    def states(self) -> list[np.ndarray]:
        """Each environment's current episode, ``(length_b,)`` state ids (as :attr:`Episodes.states`)."""
        return [self.buf[b, :n] for b, n in enumerate(self.length)]


def _rollout_batched(net, env, feats, goals_global, state, prev_action, starts, episodes, gen, cfg):
    """:func:`_rollout` with the targets' half of the pair layer computed once per rollout for every target.

    The weights do not change within a rollout, so ``W_g f_g`` of each target (``(G, 512)``,
    :meth:`GeneralisationNet.goal_projection`) serves every step of every environment that acts
    for it. Also returns ``goal_slots: (T, B)``, each step's target as an index into ``goals_global``,
    and ``inputs``, the steps' :class:`~.net.Inputs` (``(T, B, ...)``), which the update reuses.
    """
    T, B = cfg.t_max, cfg.envs
    states, goal_slots, actions, prev_actions, loop_labels, next_states = (np.empty((T, B), np.int64)
                                                                           for _ in range(6))
    transitions = env.scene_set.transitions
    rewards, dones, reset = np.empty((T, B), np.float32), np.empty((T, B), bool), np.empty((T, B), bool)
    per_room = np.zeros(env.scene_set.num_scenes, np.int64)
    start_state = state
    starts_np = starts.numpy().copy()
    inputs = []
    with torch.no_grad():
        g_proj = net.goal_projection(feats[torch.from_numpy(np.asarray(goals_global))])  # (G, 512)
        for t in range(T):
            states[t], goal_slots[t], reset[t] = env.state, env.goal_index, starts_np
            prev_actions[t] = prev_action.numpy()
            loop_labels[t] = episodes.step(env.state, starts_np)
            logits, _, _, state, x = net.act(feats[torch.from_numpy(states[t])],
                                             g_proj[torch.from_numpy(goal_slots[t])], prev_action, state,
                                             torch.from_numpy(reset[t]))
            inputs.append(x)
            prev_action = torch.multinomial(F.softmax(logits, -1), 1, generator=gen).squeeze(-1)
            actions[t] = prev_action.numpy()
            next_states[t] = transitions[states[t], actions[t]]  # before any reset (MgCl reads it)
            step = env.step(actions[t])
            dones[t] = step.terminated | step.truncated
            rewards[t] = step.reward
            per_room += np.bincount(env.scene_of_env[step.terminated], minlength=len(per_room))
            starts_np = dones[t].copy()
        starts = torch.from_numpy(starts_np)
        _, bootstrap, _, _, _ = net.act(feats[torch.from_numpy(env.state)], g_proj[torch.from_numpy(env.goal_index)],
                                        prev_action, state, starts)
    r = {k: torch.from_numpy(v) for k, v in dict(states=states, goal_slots=goal_slots, actions=actions,
                                                 prev_actions=prev_actions, rewards=rewards, dones=dones, reset=reset,
                                                 loop_labels=loop_labels, next_states=next_states).items()}
    r.update(goals=torch.from_numpy(np.asarray(goals_global))[r["goal_slots"]], bootstrap=bootstrap,
             inputs=Inputs(*(None if x[0] is None else torch.stack(x) for x in zip(*inputs))),
             start_state=start_state, reached=int(per_room.sum()), per_room=per_room,
             goal_sets=mgcl_goal_sets(env.goal_scene, env.scene_of_env) if cfg.mgcl else None)
    return r, state, prev_action, starts


def update_batched(net, cfg, r, feats, episodes, optimizers, rng, goals_global, flat_grads=None) -> dict:
    """:func:`update` with :meth:`GeneralisationNet.unroll_batched`: the same losses (Eq. 1-7) and steps.

    The targets' half of the pair layer is taken once per target (``goals_global: (G,)`` state
    ids) and gathered for the rollout's ``goal_slots``; the layers that read the views are not run
    again: their outputs while acting, at the same weights, are reused (``r["inputs"]``), and only
    their gradients are computed. ``flat_grads``: two :class:`FlatGradients`
    (the A3C step's, the auxiliary step's) for a network made flat by :func:`_optimizers`.
    """
    targets = net.goal_projection(feats[torch.from_numpy(np.asarray(goals_global))])  # (G, 512)
    logits, values, loop_logits, _, free = net.unroll_batched(feats[r["states"]], targets[r["goal_slots"]],
                                                              r["prev_actions"], r["start_state"], r["reset"],
                                                              reuse=r.get("inputs"), return_goal_free=True)
    relabelled = None
    if cfg.mgcl:  # Algorithm 1's "train for other goal g'", on the same rollout's outputs
        steps, envs, slots, returns = mgcl_samples(r["next_states"].numpy(), r["goal_slots"].numpy(),
                                                   r["dones"].numpy(), goals_global, r["goal_sets"],
                                                   cfg.gamma)
        if len(steps):
            lg, v = net.heads(free.rows(steps, envs), targets[slots])
            relabelled = (lg, v, r["actions"][steps, envs], returns)
    clips = None if flat_grads is None else tuple(g.clipped for g in flat_grads)
    return _step(net, cfg, r, logits, values, loop_logits, feats, episodes, optimizers, rng, clips, relabelled)


def mgcl_goal_sets(goal_scene: np.ndarray, scene_of_env: np.ndarray) -> list[np.ndarray]:
    """Each environment's candidate targets for MgCl, as slots of the goals (``(G,)`` scene of each goal,
    ``(B,)`` scene of each environment): the targets of its own room only."""
    return [np.flatnonzero(goal_scene == s) for s in scene_of_env]


def mgcl_samples(next_states: np.ndarray, goal_slots: np.ndarray, dones: np.ndarray, goals_global: np.ndarray,
                 goal_sets: Sequence[np.ndarray], gamma: float):
    """MgCl's relabelled samples of one rollout (Sec. III-D, Algorithm 1), as index arrays into it.

    ``next_states, goal_slots, dones: (T, B)``: the state each step's action reached (before any reset),
    the slot (into ``goals_global: (G,)``, global state ids) of the target acted for, and where an episode
    ended; ``goal_sets``: per environment, the slots of the targets it may be relabelled with
    (:func:`mgcl_goal_sets`). Returns ``(steps, envs, slots, returns)``, each ``(n,)`` (``returns`` float32):
    sample ``i`` is step ``steps[i]`` of environment ``envs[i]`` for target ``slots[i]`` with n-step return
    ``returns[i]`` (:func:`mgvn.mgcl.relabel_for_goals`: reward 1 and a terminal where that target was
    reached, segments never crossing an episode's end).
    """
    goals_global = np.asarray(goals_global)
    T, B = next_states.shape
    out = ([], [], [], [])
    for b in range(B):
        slot_of = {int(goals_global[k]): int(k) for k in goal_sets[b]}
        for rl in relabel_for_goals(next_states[:, b], goals_global[goal_slots[:, b]], dones[:, b],
                                    list(slot_of), gamma):
            for acc, x in zip(out, (rl.steps, np.full(len(rl.steps), b), np.full(len(rl.steps), slot_of[rl.goal]),
                                    rl.returns)):
                acc.append(x)
    if not out[0]:
        return (*(torch.zeros(0, dtype=torch.long) for _ in range(3)), torch.zeros(0))
    steps, envs, slots, returns = (np.concatenate(x) for x in out)
    return (torch.from_numpy(steps.astype(np.int64)), torch.from_numpy(envs.astype(np.int64)),
            torch.from_numpy(slots.astype(np.int64)), torch.from_numpy(returns.astype(np.float32)))


class FlatGradients:
    """A loss's gradients written into one flat tensor, in parameter order (:mod:`mgvn.flatparams`).

    With the parameters and RMSProp statistics flat too (:func:`_optimizers` ``flat=True``), the
    norm, the clip and each line of :class:`~mgvn.a3c.SharedRMSprop` are one kernel each instead
    of one per parameter tensor. A parameter the loss does not reach gets a zero gradient where
    :func:`_clipped_grads` gives ``None`` and the step skips it: the same step, since which
    parameters a loss reaches is fixed by the model, so that part's statistics stay zero and
    ``lr * 0 / (sqrt(0) + eps)`` moves nothing.
    """

    def __init__(self, params: list):
        self.flat = torch.zeros(sum(p.numel() for p in params))
        self.views = views_like(self.flat, params)
        self._zeros: dict[int, torch.Tensor] = {}

    def clipped(self, loss: torch.Tensor, params: list, max_norm: float, retain_graph: bool = False):
        """As :func:`_clipped_grads`: the gradients (views of :attr:`flat`), clipped to ``max_norm``; their norm."""
        grads = torch.autograd.grad(loss, params, retain_graph=retain_graph, allow_unused=True)
        pieces = [g.reshape(-1) if g is not None else self._zeros.setdefault(i, torch.zeros(p.numel()))
                  for i, (p, g) in enumerate(zip(params, grads))]
        torch.cat(pieces, out=self.flat)
        norm = float(torch.linalg.vector_norm(self.flat))
        scale = min(1.0, max_norm / (norm + 1e-6))
        if scale < 1.0:
            self.flat.mul_(scale)
        return self.views, norm


def _optimizers(cfg, net, square_avg=None, flat: bool = False):
    """The A3C step's and the auxiliary step's RMSProp, each with statistics of its own; and those statistics.

    ``flat``: the network's parameters and both statistics become views of one tensor each
    (:func:`mgvn.flatparams.flatten_parameters_`), for :class:`FlatGradients`.
    """
    if flat:
        flatten_parameters_(net)
    params = list(net.parameters())
    n = sum(p.numel() for p in params)
    sq = square_avg or ((views_like(torch.zeros(n), params), views_like(torch.zeros(n), params)) if flat else
                        ([torch.zeros_like(p) for p in params], [torch.zeros_like(p) for p in params]))
    return (SharedRMSprop(params, sq[0], cfg.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps),
            SharedRMSprop(params, sq[1], cfg.aux_lr_scale * cfg.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps)), sq


# ------------------------------------------------------------------ training

def train(cfg: GeneralisationConfig, checkpoint: str | Path | None = None, progress: bool = True,
          callback=None, rooms: Sequence[SceneGraph] | None = None, implementation: str = "batched") -> TrainResult:
    """Train one Fig. 8 model on ``cfg.rooms`` training rooms; resume from ``checkpoint`` if it exists.

    ``callback(*_)`` is called after every rollout (the runner's claim check); ``rooms``: prebuilt
    rooms to train in instead of ``cfg``'s (:func:`room_set`). A resumed run
    keeps its network, optimizer statistics, curve and frames, and starts new episodes.
    ``implementation``: one of :data:`IMPLEMENTATIONS`, the same equations run batched or step by step.
    """
    cfg.validate()
    if implementation not in IMPLEMENTATIONS:
        raise ValueError(f"implementation must be one of {', '.join(IMPLEMENTATIONS)}, got {implementation!r}")
    batched = implementation == "batched"
    if cfg.mgcl and not batched:
        raise ValueError("MgCl (mgcl=True) is run by the batched learner only: use implementation='batched'")
    torch.set_num_threads(threads_for(1, cfg.threads_per_worker))
    torch.manual_seed(cfg.seed)
    scene_set, feats, goals = room_set(cfg, rooms)
    env = MultiSceneNavigation(scene_set, goals, cfg.envs, seed=cfg.seed, max_episode_steps=cfg.max_episode_steps)
    goals_global = env.goals
    net = network(cfg)
    optimizers, square_avg = _optimizers(cfg, net, flat=batched)
    flat_grads = (FlatGradients(list(net.parameters())), FlatGradients(list(net.parameters()))) if batched else None
    frames, curve, scene_curves, stats, prior_wall = 0, [], [[] for _ in range(scene_set.num_scenes)], {}, 0.0
    ckpt = Path(checkpoint) if checkpoint else None
    d = resume_from(ckpt, cfg)
    if d is not None:
        net.load_state_dict(d["model"])
        for mine, saved in zip(square_avg[0] + square_avg[1], d["square_avg"] + d["aux_square_avg"]):
            mine.copy_(saved)
        frames, curve, prior_wall = int(d["frames"]), list(d["curve"]), float(d["wall_time_s"])
        scene_curves, stats = [list(c) for c in d["scene_curves"]], json.loads(d["stats"])
    gen = torch.Generator().manual_seed(cfg.seed + frames)
    rng = np.random.default_rng(cfg.seed + frames + 1)
    state, prev_action = net.initial_state(cfg.envs), torch.full((cfg.envs,), -1, dtype=torch.long)
    starts = torch.ones(cfg.envs, dtype=torch.bool)
    episodes = EpisodeBuffer(cfg.envs, len(feats)) if batched else Episodes(cfg.envs)
    bar = Progress(cfg.total_frames, frames, progress, cfg.method)
    t0, last_ckpt = time.time(), frames
    sums: dict[str, float] = {}
    n_updates = 0

    def save():
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(ckpt, {"model": net.state_dict(), "square_avg": square_avg[0], "aux_square_avg": square_avg[1],
                               "config": json.dumps(dataclasses.asdict(cfg)), "frames": frames, "curve": curve,
                               "scene_curves": scene_curves, "stats": json.dumps(stats),
                               "wall_time_s": prior_wall + time.time() - t0})

    while frames < cfg.total_frames:
        rollout = _rollout_batched if batched else _rollout
        r, state, prev_action, starts = rollout(net, env, feats, goals_global, state, prev_action, starts, episodes,
                                                gen, cfg)
        state = type(state)(*(None if x is None else x.detach() for x in state))
        if batched:
            s = update_batched(net, cfg, r, feats, episodes, optimizers, rng, goals_global, flat_grads)
        else:
            s = update(net, cfg, r, feats, episodes, optimizers, rng)
        n = r["actions"].numel()
        frames += n
        record_episodes(curve, frames, r["reached"])
        for k, c in enumerate(scene_curves):
            record_episodes(c, frames, int(r["per_room"][k]))
        n_updates += 1
        for k, v in s.items():
            if v == v:  # NaN (no valid pairs) is left out of the means
                sums[k] = sums.get(k, 0.0) + v
        stats = {**{k: v / n_updates for k, v in sums.items()}, "updates": n_updates,
                 "episodes": int(sum(curve))}
        bar.update(n, curve)
        if callback is not None:
            callback(frames, s, net)
        if ckpt is not None and cfg.checkpoint_every and frames - last_ckpt >= cfg.checkpoint_every:
            save()
            last_ckpt = frames
    bar.close()
    if ckpt is not None:
        save()
    width = len(curve)
    curves = np.array([c + [0] * (width - len(c)) for c in scene_curves], dtype=np.int64)
    goals_flat = np.concatenate([scene_set.global_ids(k, g) for k, g in enumerate(goals)])
    return TrainResult(cfg, net, goals_flat, np.asarray(curve, dtype=np.int64), frames,
                       prior_wall + time.time() - t0, stats, scene_set=scene_set, scene_curves=curves)


# ------------------------------------------------------------------ acting and testing

class FeaturePolicy:
    """A trained :class:`GeneralisationNet` as a policy (:mod:`mgvn.evaluation`) in one room: greedy or sampling.

    Acting reads each view's input projections from a table over the room's states
    (:meth:`GeneralisationNet.state_tables`), built at the network's weights when it first acts and
    rebuilt should they change; :attr:`last_logits` holds the last step's ``(B, 3)`` logits.
    """

    def __init__(self, net: GeneralisationNet, scene: SceneGraph, greedy: bool = True, branch=None,
                 backbone: str | None = None):
        self.net, self.greedy = net.eval(), greedy
        self.feats = torch.tensor(scene_features(scene, backbone or getattr(net, "backbone", "efficientnet-lite0")))
        self.state, self.prev_action, self.reset_mask = None, None, None
        self.last_logits: torch.Tensor | None = None
        self._tables, self._weights_version, self._params = None, None, list(net.parameters())

    @classmethod
    def make(cls, net, scene, greedy=True, branch=None):
        return cls(net, scene, greedy, branch)

    def reset(self, mask: np.ndarray) -> None:
        mask = torch.as_tensor(np.asarray(mask, dtype=bool))
        if self.state is None or len(self.state.h_s) != len(mask):
            self.state = self.net.initial_state(len(mask))
            self.prev_action = torch.full((len(mask),), -1, dtype=torch.long)
            self.reset_mask = torch.ones(len(mask), dtype=torch.bool)
        else:
            self.reset_mask = self.reset_mask | mask

    def _current_tables(self):
        version = [(id(p), p._version) for p in self._params]  # in-place updates bump _version
        if self._tables is None or version != self._weights_version:
            self._tables, self._weights_version = self.net.state_tables(self.feats), version
        return self._tables

    @torch.no_grad()
    def _logits(self, states, goals):
        if self.state is None or len(self.state.h_s) != len(states):
            self.reset(np.ones(len(states), dtype=bool))
        s = torch.as_tensor(np.asarray(states, dtype=np.int64))
        g = torch.as_tensor(np.asarray(goals, dtype=np.int64))
        logits, _, _, self.state = self.net.act_from_tables(self._current_tables(), s, g, self.prev_action,
                                                            self.state, self.reset_mask)
        self.reset_mask = torch.zeros(len(states), dtype=torch.bool)
        self.last_logits = logits
        return logits

    def act(self, states, goals, rng: np.random.Generator) -> np.ndarray:
        logits = self._logits(states, goals)
        a = logits.argmax(-1).numpy() if self.greedy else sample_rows(F.softmax(logits, -1).numpy().astype(np.float64),
                                                                      rng)
        self.prev_action = torch.as_tensor(a, dtype=torch.long)
        return a

    def action_probs(self, states, goals) -> np.ndarray:
        p = F.softmax(self._logits(states, goals), -1).numpy()
        self.prev_action = torch.as_tensor(p.argmax(-1), dtype=torch.long)
        return p


def held_out_success(net: GeneralisationNet, rooms: Sequence[str] | None = None, num_goals: int = GOALS_PER_ROOM,
                 goal_seed: int = 0, episodes_per_goal: int = 20, max_steps: int = TEST_MAX_STEPS,
                 seed: int = 12345) -> dict:
    """Fig. 8's metric: success rate in rooms never trained on, for the network (greedy and sampling), random and oracle.

    Returns ``{"rooms": [...], "max_steps": ..., policy: {"success_rate": mean over rooms,
    "per_room": {room: rate}}}`` for ``greedy``, ``sampling``, ``random``, ``oracle``; every policy
    meets the same starts and targets.
    """
    rooms = tuple(held_out_rooms() if rooms is None else rooms)
    out = {"rooms": list(rooms), "max_steps": int(max_steps), "episodes_per_goal": int(episodes_per_goal)}
    per = {k: {} for k in ("greedy", "sampling", "random", "oracle")}
    for name in rooms:
        room = load_room(name)
        goals = room_goals(room, num_goals, goal_seed)
        policies = {"greedy": FeaturePolicy(net, room, True), "sampling": FeaturePolicy(net, room, False),
                    "random": RandomPolicy(), "oracle": ShortestPathPolicy(room)}
        for k, pol in policies.items():
            per[k][name] = evaluate_episodes(room, pol, goals, episodes_per_goal, max_steps, seed).success_rate
    for k, v in per.items():
        out[k] = {"success_rate": float(np.mean(list(v.values()))), "per_room": v}
    return out
