"""Target-driven visual navigation, TdVN (Zhu et al. 2017): a baseline of Fig. 7 (Sec. V-C).

A feed-forward siamese actor-critic over frozen, pretrained image features (Zhu et al.,
Sec. IV, Fig. 4). The last four views of the agent and four copies of the target view
each pass through one shared ("siamese") layer; a fusion layer joins them; each scene
owns a further layer and its policy and value heads. Rao et al. describe it in a sentence
(Sec. V-C) and set nothing; the settings are those of Zhu et al.'s code
(``icra2017-visual-navigation``: ``network.py``, ``scene_loader.py``, ``constants.py``).

=========================  ======================================  ============================
setting                    value                                   source (Zhu et al.'s code)
=========================  ======================================  ============================
input features             1280 per view (EfficientNet-Lite0)      ResNet-50, 2048 (deviation)
history                    4 views, oldest first; at an episode    ``HISTORY_LENGTH``,
                           start the first view 4 times            ``scene_loader.py``
target                     the goal view's features 4 times        ``_tiled_state``
siamese layer (shared)     FC 4 x 1280 -> 512, ReLU                ``network.py`` (8192 -> 512)
fusion layer (shared)      FC 1024 -> 512, ReLU                    ``network.py``
scene-specific layer       FC 512 -> 512, ReLU, one per scene      ``network.py``
policy, value (per scene)  FC 512 -> 3 (softmax), FC 512 -> 1      ``network.py`` (4 actions:
                                                                   deviation)
initialisation             uniform in +-1/sqrt(fan in), weights    ``network.py``
                           and biases (PyTorch's default)
A3C                        t_max 5, gamma 0.99, 20 threads         ``constants.py``
loss                       summed over a rollout's steps; value    ``network.py``
                           weight 0.25, entropy 0.01               (``0.5 * l2_loss``)
optimizer                  RMSProp alpha 0.99, eps 1e-5 outside    ``constants.py``: eps 0.1
                           the root, lr 7e-4; clip norm 40         inside the root (deviation)
reward                     binary: 1 at the goal, else 0           Rao et al. Sec. III-A
                                                                   (interpretation); the code:
                                                                   ``SHAPED_REWARD``
=========================  ======================================  ============================

**The trainer** (:func:`train`) is a learner of its own (no LSTM, no images): one
features table per scene, ``(N, D) float32`` (:func:`mgvn.features.scene_features`,
concatenated with global state ids for several scenes). Per rollout of ``t_max`` steps of
``num_envs`` environments (environment ``e`` in scene ``e % S``):

1. act without gradients: :func:`history_rows` turns the states visited into rows of the
   table, ``table[rows]: (B, 4, D)`` per step; the goal's row is tiled by
   :meth:`TdVNNet.forward`; each step's reward is :func:`tdvn_reward`;
2. the network again on the whole rollout with gradients, the n-step returns
   (:func:`mgvn.a3c.n_step_returns`) and the losses (:func:`mgvn.a3c.a3c_losses`):
   ``loss = policy_loss + value_coef * value_loss - ent_coef * entropy``, summed over a
   rollout's steps as in the code and divided by the ``B`` environments only, each standing
   for one of the code's threads;
3. one clip of the whole gradient and the RMSProp step (:class:`mgvn.a3c.SharedRMSprop`).

Synchronous, like the generalisation learner: one process steps every environment, so a run
is deterministic for a seed, also across a resume.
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
from torch import nn

from ..envs import SceneSet
from ..features import BACKBONES, scene_features
from ..nets import NUM_ACTIONS, BranchedLinear, as_route
from ..runs import (Progress, TrainResult, env_state, load_env_state, record_episodes, resume_from, save_checkpoint,
                    scenes_and_envs, threads_for)
from ..scenes.graph import SceneGraph
from ..scenes.spec import CATEGORIES

METHOD = "tdvn"

SHAPED_REWARD = {"goal_reward": 10.0, "step_reward": -0.01, "collision_reward": -0.1}
"""Zhu et al.'s own reward (``scene_loader.py``): ``dataclasses.replace(cfg, **SHAPED_REWARD)``."""

ZHU_OPTIMIZER = {"rmsprop_eps": 0.1, "eps_inside_sqrt": True}
"""Zhu et al.'s RMSProp (``constants.py``, TensorFlow's form): ``dataclasses.replace(cfg, **ZHU_OPTIMIZER)``."""


@dataclasses.dataclass(frozen=True)
class TdVNConfig:
    """TdVN's network, A3C and reward settings (module docstring: the table and its sources)."""

    # DEVIATION: EfficientNet-Lite0 ImageNet features (1280-D, from the feature cache) stand in for
    # Zhu et al.'s ResNet-50 (2048-D): about a tenth of the multiply-adds on these CPUs; the
    # layers above keep their sizes. A ResNet-50 cache runs with feature_dim=2048.
    # (book: How we read the paper, read-tdvn-features)
    feature_dim: int = 1280
    """Length ``D`` of one view's frozen features."""
    history: int = 4
    """Views stacked as the state (and copies of the target view): ``HISTORY_LENGTH``."""
    embed_dim: int = 512
    """Output of the shared siamese layer, applied to state and target alike."""
    fusion_dim: int = 512
    """Output of the shared fusion layer on ``concat(state, target)`` embeddings (1024 -> 512)."""
    scene_dim: int = 512
    """Output of the scene-specific layer below each scene's policy and value."""
    # DEVIATION: 3 actions, not Zhu et al.'s 4: this world's agent moves forward and rotates
    # left or right (Rao et al. Sec. III-A); it has no MoveBackward.
    # (book: How we read the paper, read-tdvn-actions)
    num_actions: int = NUM_ACTIONS
    """Policy outputs: MoveForward, RotateLeft, RotateRight."""
    t_max: int = 5
    """Steps per rollout (``LOCAL_T_MAX``)."""
    gamma: float = 0.99
    """Discount (``GAMMA``)."""
    lr: float = 7e-4
    """RMSProp learning rate: the code samples log-uniformly in [1e-4, 1e-2] at 0.4226, 7.0e-4."""
    rmsprop_alpha: float = 0.99
    """RMSProp decay (``RMSP_ALPHA``)."""
    # DEVIATION: Zhu et al.'s code adds epsilon 0.1 inside RMSProp's root (TensorFlow's form). With
    # it the step is about lr * g / 0.32, and on the tiny room TdVN stayed near the random level in
    # 60,000 frames, on the binary reward and on their shaped one alike; with this library's A3C
    # setting (1e-5, PyTorch's form) it learnt most of the task in the same frames
    # (results/pilot-tdvn-optimizer/, scripts/pilot_tdvn_optimizer.py).
    # (book: How we read the paper, read-tdvn-optimizer)
    rmsprop_eps: float = 1e-5
    """RMSProp epsilon; Zhu et al.'s ``RMSP_EPSILON`` is 0.1, inside the root (``eps_inside_sqrt=True``)."""
    eps_inside_sqrt: bool = False
    """Epsilon inside the square root (TensorFlow's RMSProp) or outside (PyTorch's; :class:`mgvn.a3c.SharedRMSprop`)."""
    ent_coef: float = 0.01
    """Entropy bonus (``ENTROPY_BETA``)."""
    value_coef: float = 0.25
    """Weight of ``sum (R - V)^2``: the code's ``0.5 * l2_loss`` is ``0.25 * sum (R - V)^2``."""
    max_grad_norm: float = 40.0
    """Clip of the whole gradient's norm (``GRAD_NORM_CLIP``)."""
    # INTERPRETATION: Fig. 7 read as every method on the paper's task, whose reward is binary
    # (Sec. III-A): Sec. V-C explains its slow learners by their "sparse and binary rewards" and
    # credits TdVN's rank to its network, not its reward; episodes per 2000 frames do not depend
    # on the reward's scale. Zhu et al.'s shaped reward: dataclasses.replace(cfg, **SHAPED_REWARD).
    # (book: How we read the paper, read-tdvn-reward)
    goal_reward: float = 1.0
    """Reward of the step that reaches the goal."""
    step_reward: float = 0.0
    """Reward of any other step."""
    collision_reward: float = 0.0
    """Reward of a blocked move (the pose does not change), instead of ``step_reward``."""

    # -- the run (as the other learners' configs)
    method: str = METHOD
    """``tdvn``: the name of the runs of this learner."""
    scene: str = "Bathroom"
    """Scene category; not used when ``scenes`` is given."""
    scenes: tuple[str, ...] | None = None
    """Several scene categories, each with its own scene-specific layer (Sec. V-C); ``None``: the one ``scene``."""
    scene_seed: int = 0
    """Which generated room of the category."""
    num_goals: int = 2
    """Goals chosen spread over each room."""
    goal_seed: int = 0
    """Seed of the goal choice."""
    backbone: str = "efficientnet-lite0"
    """The frozen feature extractor (:data:`mgvn.features.BACKBONES`); its width must be ``feature_dim``."""
    total_frames: int = 100_000
    """Environment frames over all environments."""
    num_envs: int = 16
    """Environments stepped at once (the code's 20 threads, each one environment; here as many as A3C's 2 x 8)."""
    seed: int = 0
    """One seed for the network, the environments and the sampling of actions."""
    threads_per_worker: int = 0
    """torch threads; 0 = every core (speed only)."""
    checkpoint_every: int = 50_000
    """Frames between checkpoints."""
    max_episode_steps: int = 5000
    """The environment's step cap, as for every learner of Fig. 7 (treated as terminal, as A3C's)."""

    num_workers = 1  # one synchronous learner: what the runner's executors read to size a run
    multibranch = True  # a scene-specific layer per scene (the runner's run names read it)

    def __post_init__(self):
        if isinstance(self.scenes, list):  # e.g. read back from JSON
            object.__setattr__(self, "scenes", tuple(self.scenes))

    @property
    def state_dim(self) -> int:
        """Input of the siamese layer: ``history * feature_dim``."""
        return self.history * self.feature_dim

    @property
    def scene_names(self) -> tuple[str, ...]:
        return tuple(self.scenes) if self.scenes is not None else (self.scene,)

    def validate(self, check_scene: bool = True) -> None:
        """Refuse a configuration that cannot work, before anything trains."""
        problems = []
        if self.method != METHOD:
            problems.append(f"method must be {METHOD!r}, got {self.method!r}")
        if check_scene:
            unknown = [s for s in self.scene_names if s not in CATEGORIES]
            if unknown:
                problems.append(f"unknown scene(s) {unknown} (choose from {', '.join(CATEGORIES)})")
        if self.scenes is not None and (not self.scenes or len(set(self.scenes)) != len(self.scenes)):
            problems.append(f"scenes must be distinct scene names, got {self.scenes!r}")
        if self.backbone not in BACKBONES:
            problems.append(f"backbone must be one of {', '.join(BACKBONES)}, got {self.backbone!r}")
        elif BACKBONES[self.backbone].dim != self.feature_dim:
            problems.append(f"feature_dim={self.feature_dim} but {self.backbone} gives {BACKBONES[self.backbone].dim}")
        for name in ("total_frames", "num_envs", "t_max", "history", "checkpoint_every", "num_goals",
                     "max_episode_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                problems.append(f"{name} must be a positive integer, got {v!r}")
        if isinstance(self.num_envs, int) and self.num_envs < len(self.scene_names):
            problems.append(f"num_envs={self.num_envs} cannot cover {len(self.scene_names)} scenes")
        for name in ("lr", "rmsprop_eps", "max_grad_norm"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1:
            problems.append(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.rmsprop_alpha < 1:
            problems.append(f"rmsprop_alpha must be in (0, 1), got {self.rmsprop_alpha}")
        if problems:
            raise ValueError("invalid TdVNConfig: " + "; ".join(problems))


class TdVNNet(nn.Module):
    """Zhu et al.'s siamese actor-critic (Fig. 4) over frozen features, ``num_scenes`` scene-specific branches.

    The shared layers are plain :class:`~torch.nn.Linear`; the scene-specific layer and the
    policy and value heads are :class:`~mgvn.nets.BranchedLinear` (one weight matrix per
    scene; each sample goes through its scene's). Every layer keeps PyTorch's default
    initialisation, which is the code's: uniform in ``+-1/sqrt(fan_in)``, biases too.
    """

    def __init__(self, cfg: TdVNConfig = TdVNConfig(), num_scenes: int = 1):
        super().__init__()
        self.cfg, self.num_scenes = cfg, num_scenes
        self.siamese = nn.Linear(cfg.state_dim, cfg.embed_dim)
        self.fusion = nn.Linear(2 * cfg.embed_dim, cfg.fusion_dim)
        self.scene_fc = BranchedLinear(num_scenes, cfg.fusion_dim, cfg.scene_dim)
        self.policy = BranchedLinear(num_scenes, cfg.scene_dim, cfg.num_actions)
        self.value = BranchedLinear(num_scenes, cfg.scene_dim, 1)

    def embed(self, history: torch.Tensor) -> torch.Tensor:
        """The siamese layer: ``(..., history, D)`` stacked views -> ``(..., embed_dim)``, for state and target."""
        # the code flattens its (D, 4) arrays feature-major; either order is a permutation of the weights
        return F.relu(self.siamese(history.flatten(-2)))

    def forward(self, state_history: torch.Tensor, goal: torch.Tensor, scene=0) -> tuple[torch.Tensor, torch.Tensor]:
        """Policy logits ``(..., 3)`` and value ``(...)``.

        ``state_history: (..., 4, D)``: the last four views' features, oldest first
        (:func:`history_rows`). ``goal``: the target's features, ``(..., D)`` (tiled four times
        here, as the code stacks the target view) or already stacked ``(..., 4, D)``.
        ``scene``: the scene of every sample, an ``int`` or a ``long`` tensor ``(...)``.
        """
        stacked = goal.dim() == state_history.dim()
        return self.heads(state_history, self.embed(goal) if stacked else self.embed_goal(goal), scene)

    def embed_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """The target's embedding: its features ``(..., D)``, tiled ``history`` times -> ``(..., embed_dim)``.

        The trainer embeds each goal once per rollout and indexes the result (:meth:`heads`).
        """
        return self.embed(goal.unsqueeze(-2).expand(*goal.shape[:-1], self.cfg.history, goal.shape[-1]))

    def heads(self, state_history: torch.Tensor, goal_embedding: torch.Tensor, scene=0
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward` from the target's embedding ``(..., embed_dim)`` (:meth:`embed_goal`)."""
        h = F.relu(self.fusion(torch.cat([self.embed(state_history), goal_embedding], dim=-1)))
        route = as_route(scene, self.num_scenes)  # computed once for the three branched layers
        z = F.relu(self.scene_fc(h, route))
        return self.policy(z, route), self.value(z, route).squeeze(-1)


def history_rows(states: torch.Tensor, episode_starts: torch.Tensor, prev: torch.Tensor | None = None,
                 history: int = 4) -> torch.Tensor:
    """The rows of the features table that make each step's state: ``(T, B, history) long``, oldest first.

    ``states: (T, B) long``: the state where each step's action is taken; ``episode_starts:
    (T, B) bool``: an episode begins at that step. At a start the history is the first state
    repeated (Zhu et al.'s ``reset``); after it each step drops the oldest row and appends
    its own state (a blocked move appends the same state again). ``prev: (B, history)``: the
    history of the step before ``states[0]`` (the last row of the previous call), or ``None``
    when every environment starts an episode at step 0. For the bootstrap state after a
    rollout, call it again with that one step and ``prev`` the rollout's last rows.
    """
    if prev is None and not bool(episode_starts[0].all()):
        raise ValueError("without prev, every environment must begin an episode at step 0")
    rows = torch.empty(*states.shape, history, dtype=torch.long)
    for t in range(states.shape[0]):
        fresh = states[t].unsqueeze(-1).expand(-1, history)
        if prev is None:
            prev = fresh
        shifted = torch.cat([prev[:, 1:], states[t].unsqueeze(-1)], dim=-1)
        prev = rows[t] = torch.where(episode_starts[t].unsqueeze(-1), fresh, shifted)
    return rows


def tdvn_reward(reached_goal: torch.Tensor, blocked: torch.Tensor, cfg: TdVNConfig) -> torch.Tensor:
    """Each step's reward, ``(...) float32``: ``goal_reward`` at the goal, else ``collision_reward``
    where the move was blocked, else ``step_reward`` (Zhu et al.'s order of cases).

    ``reached_goal, blocked: (...) bool``. In this world only MoveForward can be blocked, and
    a blocked move leaves the state as it was: ``blocked = reached == states``.
    """
    other = torch.where(blocked, torch.tensor(cfg.collision_reward), torch.tensor(cfg.step_reward))
    return torch.where(reached_goal, torch.tensor(cfg.goal_reward), other).float()


# ------------------------------------------------------------------ training

def _prepare(cfg: TdVNConfig, scene):
    """The scene (or :class:`SceneSet`), its features table ``(N, D)``, the goals (global ids) and the environments."""
    cfg.validate(check_scene=scene is None)
    scene, goals, env = scenes_and_envs(cfg, scene, cfg.num_envs)
    if cfg.scenes is None:
        env_scene, feats = np.zeros(cfg.num_envs, dtype=np.int64), scene_features(scene, cfg.backbone)
    else:
        env_scene = env.scene_of_env
        feats = np.concatenate([scene_features(sc, cfg.backbone) for sc in scene.scenes])  # global ids
    return (scene, torch.tensor(np.asarray(feats, dtype=np.float32)), np.asarray(goals), env,
            torch.from_numpy(np.asarray(env_scene, dtype=np.int64)))


def network(cfg: TdVNConfig) -> TdVNNet:
    """An untrained network of a run's shape: one scene-specific branch per scene."""
    return TdVNNet(cfg, num_scenes=len(cfg.scene_names))


def train(cfg: TdVNConfig, checkpoint: str | Path | None = None, progress: bool = True,
          scene: SceneGraph | Sequence[SceneGraph] | SceneSet | None = None, callback=None) -> TrainResult:
    """Train TdVN on ``cfg.scene`` (or ``cfg.scenes``); resume from ``checkpoint`` if it exists (module docstring).

    ``scene``: a prebuilt scene (its name is then a label), or one per name of ``cfg.scenes``.
    ``callback(frames, stats, net)``: called after every update. Deterministic for a seed, also
    across a resume.
    """
    # -- setup: scene, features, environments, network, optimizer
    from ..a3c import SharedRMSprop, a3c_losses, n_step_returns  # the A3C pieces (mgvn.a3c imports the baselines)

    torch.set_num_threads(threads_for(1, cfg.threads_per_worker))
    scene, feats, goals, env, env_scene = _prepare(cfg, scene)
    torch.manual_seed(cfg.seed)
    net = network(cfg)
    params = list(net.parameters())
    square_avg = SharedRMSprop.make_state(params)
    optimizer = SharedRMSprop(params, square_avg, cfg.lr, cfg.rmsprop_alpha, cfg.rmsprop_eps, cfg.eps_inside_sqrt)
    transitions = np.ascontiguousarray(scene.transitions, dtype=np.int64)  # (N, 3)
    gen = torch.Generator().manual_seed(cfg.seed)
    T, B = cfg.t_max, cfg.num_envs
    multi = isinstance(scene, SceneSet)
    scene_curves = [[] for _ in range(scene.num_scenes)] if multi else None
    frames, curve, prior_wall = 0, [], 0.0
    stats = {"episodes": 0, "updates": 0}
    hist = torch.zeros(B, cfg.history, dtype=torch.long)  # each environment's last views (rows of feats)
    starts = torch.ones(B, dtype=torch.bool)  # an episode begins at the next step

    ckpt = Path(checkpoint) if checkpoint else None
    d = resume_from(ckpt, cfg)
    if d is not None:
        net.load_state_dict(d["model"])
        for v, saved in zip(square_avg, d["square_avg"]):
            v.copy_(saved)
        frames, curve, stats, prior_wall = int(d["frames"]), list(d["curve"]), json.loads(d["stats"]), float(d["wall_time_s"])
        if multi:
            scene_curves = [list(c) for c in d["scene_curves"]]
        load_env_state(env, d["env"])
        gen.set_state(d["gen"])
        hist, starts = d["history"], d["starts"]
    start_time = time.time()

    def elapsed() -> float:  # training wall time summed over every sitting of this run
        return prior_wall + time.time() - start_time

    def save() -> None:
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(ckpt, {
            "model": net.state_dict(), "square_avg": [v.clone() for v in square_avg], "frames": int(frames),
            "curve": [int(x) for x in curve], "stats": json.dumps(stats), "config": json.dumps(dataclasses.asdict(cfg)),
            "wall_time_s": float(elapsed()), "env": env_state(env), "gen": gen.get_state(), "history": hist,
            "starts": starts, **({"scene_curves": [[int(x) for x in c] for c in scene_curves]} if multi else {})})

    # -- the main loop: a rollout without gradients, then one update on it
    # DEVIATION: Zhu et al. run 20 asynchronous threads of one environment each; here one synchronous
    # learner steps num_envs environments, the loss of a rollout divided by their number, so each
    # environment's share of a step is one thread's. (book: How we read the paper, read-tdvn-learner)
    bar = Progress(cfg.total_frames, frames, progress, f"{cfg.method} {scene.name} {len(goals)} goals")
    next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    goal_feats = feats[torch.from_numpy(goals)]  # (G, D)
    try:
        while frames < cfg.total_frames:
            rows = torch.empty(T, B, cfg.history, dtype=torch.long)
            goal_slots, actions = torch.empty(T, B, dtype=torch.long), torch.empty(T, B, dtype=torch.long)
            rewards, dones = torch.empty(T, B), torch.empty(T, B, dtype=torch.bool)
            reached_goals = 0
            with torch.no_grad():
                goal_emb = net.embed_goal(goal_feats)  # (G, embed_dim): each goal once per rollout
                for t in range(T):
                    state = torch.from_numpy(env.state.copy())
                    hist = rows[t] = history_rows(state[None], starts[None], hist, cfg.history)[0]
                    goal_slots[t] = torch.from_numpy(env.goal_index.copy())
                    logits, _ = net.heads(feats[hist], goal_emb[goal_slots[t]], env_scene)
                    actions[t] = torch.multinomial(F.softmax(logits, -1), 1, generator=gen).squeeze(-1)
                    a = actions[t].numpy()
                    blocked = torch.from_numpy(transitions[env.state, a] == env.state)
                    step = env.step(a)
                    rewards[t] = tdvn_reward(torch.from_numpy(step.terminated), blocked, cfg)
                    # as A3C's (read-cap-terminal): an episode cut by the step cap counts as terminal
                    dones[t] = torch.from_numpy(step.terminated | step.truncated)
                    reached_goals += int(step.terminated.sum())
                    if multi:
                        for k, c in enumerate(scene_curves):
                            record_episodes(c, frames + (t + 1) * B, int(step.terminated[env.scene_of_env == k].sum()))
                    record_episodes(curve, frames + (t + 1) * B, int(step.terminated.sum()))
                    starts = dones[t].clone()
                # bootstrap V(s_T, g_T); n_step_returns ignores it where the episode ended
                last = history_rows(torch.from_numpy(env.state.copy())[None], starts[None], hist, cfg.history)[0]
                _, bootstrap = net.heads(feats[last], goal_emb[torch.from_numpy(env.goal_index.copy())], env_scene)
            logits, values = net.heads(feats[rows], net.embed_goal(goal_feats)[goal_slots], env_scene.expand(T, B))
            returns = n_step_returns(rewards, dones, bootstrap, cfg.gamma)  # Eq. 1 of Rao et al.
            pl, vl, en = a3c_losses(logits, values, actions, returns)  # summed over the rollout's steps
            loss = (pl + cfg.value_coef * vl - cfg.ent_coef * en) / B  # per environment, as per thread in the code
            for p in params:
                p.grad = None
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm))
            optimizer.step([p.grad for p in params])
            frames += T * B
            stats["episodes"] += reached_goals
            stats["updates"] += 1
            stats.update(loss=float(loss.detach()), entropy=float(en.detach()) / (T * B),
                         value_loss=float(vl.detach()) / (T * B), grad_norm=grad_norm)
            bar.update(T * B, curve)
            if callback is not None:
                callback(frames, stats, net)
            if ckpt is not None and (frames >= next_ckpt or frames >= cfg.total_frames):
                save()
                next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    finally:
        bar.close()
    per_scene = None
    if multi:
        per_scene = np.array([c + [0] * (len(curve) - len(c)) for c in scene_curves], dtype=np.int64)
    return TrainResult(cfg, net, goals, np.array(curve, dtype=np.int64), frames, elapsed(), stats,
                       scene if multi else None, per_scene)


def identity_without_unused_fields(identity: dict) -> dict:
    """A run's identity (:func:`mgvn.runner.run_identity`) without ``scenes=None`` (a one-scene run)."""
    return {k: v for k, v in identity.items() if not (k == "scenes" and v is None)}


# ------------------------------------------------------------------ the trained policy

class TdVNPolicy:
    """A trained :class:`TdVNNet` as a policy in one scene (:mod:`mgvn.evaluation`): greedy or sampling.

    It keeps each environment's last ``history`` views, as the network was trained on, and
    starts a fresh history where :meth:`reset` is told an episode begins. ``branch``: the
    scene's index among the run's scenes (its scene-specific layer; 0 with one scene).
    """

    def __init__(self, net: TdVNNet, scene: SceneGraph, greedy: bool = True, branch: int | None = None,
                 backbone: str = "efficientnet-lite0"):
        self.net, self.greedy, self.branch = net.eval(), greedy, int(branch or 0)
        self.feats = torch.tensor(np.asarray(scene_features(scene, backbone), dtype=np.float32))
        self.hist, self.starts = None, None

    @classmethod
    def make(cls, net, scene, greedy: bool = True, branch: int | None = None) -> "TdVNPolicy":
        """The runner's policy factory."""
        return cls(net, scene, greedy, branch, getattr(net.cfg, "backbone", "efficientnet-lite0"))

    def reset(self, mask: np.ndarray) -> None:
        mask = torch.as_tensor(np.asarray(mask, dtype=bool))
        if self.hist is None or len(self.hist) != len(mask):
            self.hist = torch.zeros(len(mask), self.net.cfg.history, dtype=torch.long)
            self.starts = torch.ones(len(mask), dtype=torch.bool)
        else:
            self.starts = self.starts | mask

    @torch.no_grad()
    def _logits(self, states, goals) -> torch.Tensor:
        if self.hist is None or len(self.hist) != len(states):
            self.reset(np.ones(len(states), dtype=bool))
        s = torch.as_tensor(np.asarray(states, dtype=np.int64))
        self.hist = history_rows(s[None], self.starts[None], self.hist, self.net.cfg.history)[0]
        self.starts = torch.zeros(len(states), dtype=torch.bool)
        g = torch.as_tensor(np.asarray(goals, dtype=np.int64))
        logits, _ = self.net(self.feats[self.hist], self.feats[g], self.branch)
        return logits

    def act(self, states, goals, rng: np.random.Generator) -> np.ndarray:
        from ..evaluation import sample_rows

        logits = self._logits(states, goals)
        if self.greedy:
            return logits.argmax(-1).numpy()
        return sample_rows(F.softmax(logits, -1).numpy().astype(np.float64), rng)

    def action_probs(self, states, goals) -> np.ndarray:
        return F.softmax(self._logits(states, goals), -1).numpy()
