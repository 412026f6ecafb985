"""Goal-conditioned DQN (Mnih et al. 2015), with HER as an option: Fig. 7's DQN and DQN+HER baselines.

Modelled on CleanRL's ``dqn_atari.py``: a replay buffer, a target network copied every
``target_network_frequency`` frames, an epsilon-greedy policy whose epsilon falls linearly
over the first ``exploration_fraction`` of training, learning that starts after
``learning_starts`` frames and one gradient step every ``train_frequency`` frames, and
the mean squared TD error. The Q-network reads the view and the goal's view
(:class:`GoalQNetwork`); the environments, the curve (episodes per 2000 frames against
environment frames), checkpoints and result files are those of A3C (:mod:`mgvn.runs`).

Settings (the paper gives none for its baselines, Sec. V-C; each is its source's
value unless the last column says how it was scaled to this task):

============================  ===========  ===================================================================
setting                       value        source
============================  ===========  ===================================================================
``lr`` (Adam)                 1e-4         CleanRL ``dqn_atari.py`` ``learning_rate``
``gamma``                     0.99         CleanRL; the paper's A3C (Sec. V)
``batch_size``                32           CleanRL
``buffer_size``               100,000      CleanRL 1,000,000 (Atari, 10M frames); ours is a seventh of a
                                           700k-frame Fig. 7 run and stores state/goal indices (2.2 MB), not images
``start_e`` -> ``end_e``      1 -> 0.01    CleanRL
``exploration_fraction``      0.10         CleanRL: epsilon reaches ``end_e`` after 10% of the frames
``learning_starts``           10,000       CleanRL 80,000 of 10M frames; scaled to our 0.1-1M-frame runs
                                           (CleanRL's ``dqn.py`` for CartPole: 10,000 of 500k)
``train_frequency``           4            CleanRL: one gradient step every 4 frames
``target_network_frequency``  1,000        CleanRL (frames between target copies)
``tau``                       1.0          CleanRL (a hard copy)
loss                          MSE          CleanRL ``F.mse_loss(td_target, old_val)`` (Mnih et al. clip the
                                           error, i.e. Huber; CleanRL and we do not); no gradient clipping
``num_envs``                  1            CleanRL (one environment, one frame per step)
``her_k``                     4            Andrychowicz et al. 2017 (k = 4 "future"); SB3 ``n_sampled_goal=4``
``her_strategy``              future       Andrychowicz et al. 2017
``her_goals``                 candidates   ours: only goal-candidate views serve as goals (:mod:`.her`)
evaluation epsilon            0.05         CleanRL's ``evaluate`` (the "sampling" policy of a result file)
``max_episode_steps``         5,000        the environment's cap, as A3C (an episode cut by it bootstraps)
============================  ===========  ===================================================================

Implementation details, each marked in the code:

1. The replay buffer stores indices into the scene's observation table: ``state``,
   ``goal``, ``next_state`` (``int32``), ``action``, ``reward``, ``terminated``.
   100,000 transitions take 2.2 MB; the images are gathered when a batch is sampled.
2. Each distinct view of a batch goes through the encoder once (``torch.unique`` over
   the batch's states and goals): exact, the gradients of repeated views add up.
3. ``next_state`` is the state the action led to, read from the transition table before
   the environment resets a finished episode (CleanRL's ``real_next_obs``).
4. Only reaching the goal is terminal; an episode cut by the step cap bootstraps from
   its last state (``terminated``, not ``truncated``, enters the TD target).
5. With ``num_envs > 1`` every step brings ``num_envs`` frames; the gradient steps and
   target copies stay tied to frames (one step per ``train_frequency`` frames).
6. HER (``method="dqn+her"``) relabels each episode when it ends (:func:`~.her.her_relabel`)
   and adds its ``her_k`` transitions per step to the same buffer.
7. Several scenes (``scenes``): the scenes' tables are one :class:`~mgvn.envs.SceneSet`
   with global state ids, environment ``e`` lives in scene ``e % len(scenes)``
   (:class:`~mgvn.envs.MultiSceneNavigation`), and one network serves all scenes
   (single-branch).
8. With a hard target update (``tau=1``) the target network is fixed between copies, so
   its encoder runs once per copy over every view of the table, and a batch's target
   values read those features (exact; the table is at most a few thousand views).
9. Adam is torch's fused implementation (``ADAM_FUSED``): the same update as the default
   one in a single pass over each parameter, and faster at the Fig. 7 grid's settings
   (``benchmarks/results/dqn-adam.json``, both measured side by side by
   ``benchmarks/bench_learners.py``); its parameters agree with the default's to float
   rounding, not bit for bit.
"""

from __future__ import annotations

import copy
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
from ..nets import NUM_ACTIONS, Encoder
from ..runs import (Progress, TrainResult, env_state, load_env_state, resume_from, observation_tensor, record_episodes,
                    save_checkpoint, scenes_and_envs, threads_for)
from ..scenes.graph import SceneGraph
from ..scenes.spec import CATEGORIES
from .her import HER_GOALS, HER_STRATEGIES, her_relabel

METHODS = ("dqn", "dqn+her")
HER_ONLY_FIELDS = ("her_k", "her_strategy", "her_goals")  # DQNConfig fields that change nothing without HER
EVAL_EPSILON = 0.05  # CleanRL's evaluation epsilon: the "sampling" policy of a result file
ADAM_FUSED = True  # detail 9: speed only; False is torch's default (per-tensor) Adam


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Everything that defines a DQN (or DQN+HER) run; settings and sources in the module docstring."""

    scene: str = "Bathroom"
    """Scene category; not used when ``scenes`` is given."""
    scenes: tuple[str, ...] | None = None
    """Several scene categories trained by one agent (Sec. V-C, single-branch); ``None``: the one ``scene``."""
    scene_seed: int = 0
    """Which generated room of the category."""
    num_goals: int = 2
    """Goals chosen spread over the room (per scene with ``scenes``)."""
    goal_seed: int = 0
    """Seed of the goal choice."""
    goals: tuple[int, ...] | None = None
    """Explicit goal states (overrides ``num_goals``; one scene only)."""
    method: str = "dqn"
    """``dqn``, or ``dqn+her`` (hindsight relabelling with ``her_k``, ``her_strategy``, ``her_goals``)."""
    total_frames: int = 100_000
    """Environment frames over all environments."""
    num_envs: int = 1  # CleanRL
    """Environments stepped at once; each step is ``num_envs`` frames."""
    # DEVIATION: CleanRL keeps 1,000,000 transitions and learns after 80,000 frames, for 10M Atari frames;
    # both are scaled to this task's runs of up to a million frames (book: How we read the paper, read-dqn-scaled)
    buffer_size: int = 100_000
    """Transitions the replay buffer holds (indices, not images: detail 1)."""
    lr: float = 1e-4  # CleanRL learning_rate
    """Adam's learning rate."""
    gamma: float = 0.99  # CleanRL; paper Sec. V
    """Discount."""
    tau: float = 1.0  # CleanRL
    """Target network update rate (1.0: a copy)."""
    target_network_frequency: int = 1000  # CleanRL
    """Frames between target network updates."""
    batch_size: int = 32  # CleanRL
    """Transitions per gradient step."""
    start_e: float = 1.0  # CleanRL
    """Epsilon at the start."""
    end_e: float = 0.01  # CleanRL
    """Epsilon at the end of exploration and after."""
    exploration_fraction: float = 0.10  # CleanRL
    """Fraction of ``total_frames`` over which epsilon falls from ``start_e`` to ``end_e``."""
    learning_starts: int = 10_000  # CleanRL 80,000 of 10M frames, scaled (module docstring)
    """Frames of acting before the first gradient step."""
    train_frequency: int = 4  # CleanRL
    """Frames between gradient steps."""
    her_k: int = 4  # Andrychowicz et al. 2017
    """HER: relabelled transitions per transition (``future``)."""
    her_strategy: str = "future"  # Andrychowicz et al. 2017
    """HER: ``future`` (goals reached later in the episode) or ``final`` (the last one)."""
    her_goals: str = "candidates"  # an interpretation (book: How we read the paper, read-her-goals)
    """HER: which reached states may serve as goals: ``candidates`` (the scene's goal candidates) or ``any``."""
    seed: int = 0
    """One seed for the network, the environments, exploration, sampling and HER."""
    threads_per_worker: int = 0
    """torch threads; 0 = every core."""
    checkpoint_every: int = 50_000
    """Frames between checkpoints."""
    max_episode_steps: int = 5000
    """The environment's step cap (truncation bootstraps: detail 4)."""

    def __post_init__(self):
        for name in ("scenes", "goals"):
            if isinstance(getattr(self, name), list):  # e.g. read back from JSON
                object.__setattr__(self, name, tuple(getattr(self, name)))

    num_workers = 1  # one learner: what the runner's executors read to size a run
    multibranch = False  # one network for every scene (the runner's run names read it)

    @property
    def use_her(self) -> bool:
        return self.method == "dqn+her"

    @property
    def scene_names(self) -> tuple[str, ...]:
        return tuple(self.scenes) if self.scenes is not None else (self.scene,)

    def validate(self, check_scene: bool = True) -> None:
        """Refuse a configuration that cannot work, before anything trains."""
        problems = []
        if self.method not in METHODS:
            problems.append(f"unknown method {self.method!r} (choose one of {', '.join(METHODS)})")
        if check_scene:
            unknown = [s for s in self.scene_names if s not in CATEGORIES]
            if unknown:
                problems.append(f"unknown scene(s) {unknown} (choose from {', '.join(CATEGORIES)})")
        if self.scenes is not None:
            if self.goals is not None:
                problems.append("explicit goals are for one scene; with scenes, give num_goals (goals per scene)")
            if self.num_envs < len(self.scenes):
                problems.append(f"num_envs={self.num_envs} cannot cover {len(self.scenes)} scenes")
        for name in ("total_frames", "num_envs", "buffer_size", "target_network_frequency", "batch_size",
                     "train_frequency", "checkpoint_every", "num_goals", "max_episode_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                problems.append(f"{name} must be a positive integer, got {v!r}")
        if not self.lr > 0:
            problems.append(f"lr must be positive, got {self.lr}")
        if not 0 < self.gamma <= 1:
            problems.append(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.tau <= 1:
            problems.append(f"tau must be in (0, 1], got {self.tau}")
        if not 0 <= self.end_e <= self.start_e <= 1:
            problems.append(f"need 0 <= end_e <= start_e <= 1, got {self.end_e}, {self.start_e}")
        if not 0 < self.exploration_fraction <= 1:
            problems.append(f"exploration_fraction must be in (0, 1], got {self.exploration_fraction}")
        if self.learning_starts < 0:
            problems.append(f"learning_starts must be >= 0, got {self.learning_starts}")
        if isinstance(self.her_k, bool) or not isinstance(self.her_k, int) or self.her_k < 1:
            problems.append(f"her_k must be a positive integer, got {self.her_k!r}")
        if self.her_strategy not in HER_STRATEGIES:
            problems.append(f"unknown her_strategy {self.her_strategy!r} (choose one of {', '.join(HER_STRATEGIES)})")
        if self.her_goals not in HER_GOALS:
            problems.append(f"unknown her_goals {self.her_goals!r} (choose one of {', '.join(HER_GOALS)})")
        if problems:
            raise ValueError("invalid DQNConfig: " + "; ".join(problems))


def identity_without_unused_fields(identity: dict) -> dict:
    """A run's identity (:func:`mgvn.runner.run_identity`) without HER's fields for plain DQN, nor ``scenes=None``."""
    drop = set(HER_ONLY_FIELDS) if identity.get("method") != "dqn+her" else set()
    return {k: v for k, v in identity.items() if k not in drop and not (k == "scenes" and v is None)}


# ------------------------------------------------------------------ network

class GoalQNetwork(nn.Module):
    """``Q(s, g, .)``: the view and the goal's view in, one value per action out.

    ==========  =====================================================  =========
    name        layer                                                  output
    ==========  =====================================================  =========
    ``encoder`` :class:`~mgvn.nets.Encoder` (conv 8x8/4 16, conv 4x4/2   256
                32, FC 256), shared by state and goal (siamese)
    ``fc``      FC 256, ReLU on concat(f_s, f_g)                        256
    ``q``       linear                                                  3
    ==========  =====================================================  =========

    Shared: the whole encoder, between the state and the goal image (as in the paper's
    network, Fig. 2). Goal-conditioned: ``fc`` and ``q``, which see both. There is no LSTM:
    DQN is feed-forward, as CleanRL's and Mnih et al.'s.
    """

    def __init__(self, feature_dim: int = 256, hidden: int = 256):
        super().__init__()
        self.encoder = Encoder(feature_dim)
        self.fc = nn.Linear(2 * feature_dim, hidden)
        self.q = nn.Linear(hidden, NUM_ACTIONS)

    def head(self, f_s: torch.Tensor, f_g: torch.Tensor) -> torch.Tensor:
        """``f_s, f_g: (B, 256)`` -> ``(B, 3)``."""
        return self.q(F.relu(self.fc(torch.cat([f_s, f_g], -1))))

    def forward(self, inputs: torch.Tensor, states: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """``inputs: (N, 3, 84, 84)`` the preprocessed observation table; ``states, goals: (B,) long`` -> ``(B, 3)``.

        Detail 2: each distinct view among ``states`` and ``goals`` is encoded once.
        """
        views, where = torch.unique(torch.cat([states, goals]), return_inverse=True)
        f = self.encoder(inputs[views])[where]
        return self.head(f[:len(states)], f[len(states):])


# ------------------------------------------------------------------ the pieces of the update

def linear_schedule(start_e: float, end_e: float, duration: float, t: int) -> float:
    """Epsilon at frame ``t``: from ``start_e`` down to ``end_e`` in ``duration`` frames, then ``end_e`` (CleanRL)."""
    slope = (end_e - start_e) / duration
    return max(slope * t + start_e, end_e)


def td_targets(rewards: torch.Tensor, terminated: torch.Tensor, next_q: torch.Tensor, gamma: float) -> torch.Tensor:
    """``y = r + gamma * max_a' Q_target(s', g, a') * (1 - terminated)`` (Mnih et al. 2015).

    ``rewards, terminated: (B,)``, ``next_q: (B, 3)`` (the target network at ``s'``) -> ``(B,)``.
    """
    return rewards + gamma * next_q.max(1).values * (1.0 - terminated.float())


class ReplayBuffer:
    """A ring of the last ``capacity`` transitions, as indices into the observation table (detail 1).

    Arrays, each ``(capacity,)``: ``states``, ``goals``, ``next_states`` (int32), ``actions`` (int8),
    ``rewards`` (float32), ``terminated`` (bool).
    """

    FIELDS = {"states": np.int32, "goals": np.int32, "actions": np.int8, "rewards": np.float32,
              "next_states": np.int32, "terminated": np.bool_}

    def __init__(self, capacity: int):
        self.capacity, self.size, self.pos = int(capacity), 0, 0
        self.data = {k: np.zeros(self.capacity, dtype=t) for k, t in self.FIELDS.items()}

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.data.values())

    def add(self, states, goals, actions, rewards, next_states, terminated) -> None:
        """Append ``M`` transitions, each argument ``(M,)``; the oldest are overwritten."""
        new = dict(states=states, goals=goals, actions=actions, rewards=rewards, next_states=next_states,
                   terminated=terminated)
        new = {k: np.asarray(v)[-self.capacity:] for k, v in new.items()}  # more than fit: the newest
        M = len(new["states"])
        where = (self.pos + np.arange(M)) % self.capacity
        for k, v in new.items():
            self.data[k][where] = v
        self.pos = int((self.pos + M) % self.capacity)
        self.size = min(self.capacity, self.size + M)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """``batch_size`` transitions drawn uniformly (with replacement), as tensors."""
        i = rng.integers(0, self.size, size=batch_size)
        return {k: torch.from_numpy(v[i].astype(np.int64) if v.dtype.kind in "iu" else v[i]) for k, v in self.data.items()}

    def state_dict(self) -> dict:
        return {"size": self.size, "pos": self.pos, **{k: torch.from_numpy(v.copy()) for k, v in self.data.items()}}

    def load_state_dict(self, d: dict) -> None:
        self.size, self.pos = int(d["size"]), int(d["pos"])
        for k in self.data:
            self.data[k][:] = d[k].numpy()


def dqn_loss(q_network: GoalQNetwork, target_network: GoalQNetwork, inputs: torch.Tensor, batch: dict,
             gamma: float, target_features: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean squared TD error of a batch (CleanRL), and ``Q(s, g, a)`` of its transitions ``(B,)``.

    ``target_features: (N, 256)``, if given, is the target network's encoder on every view
    (detail 8); otherwise the target network encodes the batch's views.
    """
    with torch.no_grad():
        if target_features is not None:
            next_q = target_network.head(target_features[batch["next_states"]], target_features[batch["goals"]])
        else:
            next_q = target_network(inputs, batch["next_states"], batch["goals"])  # (B, 3)
        td_target = td_targets(batch["rewards"], batch["terminated"], next_q, gamma)
    old_val = q_network(inputs, batch["states"], batch["goals"]).gather(1, batch["actions"].unsqueeze(1)).squeeze(1)
    return F.mse_loss(td_target, old_val), old_val


# ------------------------------------------------------------------ training

def _prepare(cfg: DQNConfig, scene):
    """The scene (or :class:`SceneSet`), its goals (global ids), HER's goal candidates and the environments."""
    cfg.validate(check_scene=scene is None)
    scene, goals, env = scenes_and_envs(cfg, scene, cfg.num_envs)
    if cfg.scenes is None:
        return scene, goals, np.asarray(scene.goal_candidates), env
    candidates = np.concatenate([scene.global_ids(k, sc.goal_candidates) for k, sc in enumerate(scene.scenes)])
    return scene, goals, candidates, env


def train(cfg: DQNConfig, checkpoint: str | Path | None = None, progress: bool = True,
          scene: SceneGraph | Sequence[SceneGraph] | SceneSet | None = None, callback=None) -> TrainResult:
    """Train DQN (or DQN+HER) on ``cfg.scene`` (or ``cfg.scenes``); resume from ``checkpoint`` if it exists.

    ``scene``: a prebuilt scene (its name is then a label), or one per name of ``cfg.scenes``.
    ``callback(frames, stats, net)``: called after every step of the environments. The run is
    deterministic for a fixed seed, also across a resume.
    """
    # -- setup: scene, environments, networks, buffer, optimizer
    scene, goals, candidates, env = _prepare(cfg, scene)
    torch.set_num_threads(threads_for(1, cfg.threads_per_worker))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1)  # exploration, buffer sampling, HER draws
    inputs = Encoder.preprocess(observation_tensor(scene))  # (N, 3, 84, 84) float32, once
    transitions = np.ascontiguousarray(scene.transitions, dtype=np.int64)  # (N, 3)
    q_network = GoalQNetwork()
    target_network = copy.deepcopy(q_network)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=cfg.lr, fused=ADAM_FUSED or None)  # detail 9
    rb = ReplayBuffer(cfg.buffer_size)
    B = cfg.num_envs
    her_goal_set = candidates if cfg.her_goals == "candidates" else None
    episode = [[] for _ in range(B)]  # HER: the next states of each environment's episode so far
    episode_start = [[] for _ in range(B)]  # ... and the (state, goal, action) of each of its steps
    multi = isinstance(scene, SceneSet)
    scene_curves = [[] for _ in range(scene.num_scenes)] if multi else None
    frames, updates, target_updates, curve, prior_wall = 0, 0, 0, [], 0.0
    hard_copy = cfg.tau == 1.0
    stats = {"episodes": 0, "relabelled": 0, "updates": 0}

    ckpt = Path(checkpoint) if checkpoint else None
    d = resume_from(ckpt, cfg)
    if d is not None:
        q_network.load_state_dict(d["model"])
        target_network.load_state_dict(d["target"])
        optimizer.load_state_dict(d["optimizer"])
        rb.load_state_dict(d["buffer"])
        frames, updates, target_updates = d["frames"], d["updates"], d["target_updates"]
        curve, stats, prior_wall = list(d["curve"]), json.loads(d["stats"]), float(d["wall_time_s"])
        if multi:
            scene_curves = [list(c) for c in d["scene_curves"]]
        _load_env_state(env, rng, d["env"])
        episode, episode_start = json.loads(d["episodes"])
    if ckpt is not None:
        ckpt.parent.mkdir(parents=True, exist_ok=True)

    def encode_table(net: GoalQNetwork) -> torch.Tensor | None:  # detail 8: (N, 256), once per target copy
        if not hard_copy:
            return None
        with torch.no_grad():
            return torch.cat([net.encoder(inputs[i:i + 256]) for i in range(0, len(inputs), 256)])

    target_features = encode_table(target_network)
    start_time = time.time()

    def elapsed() -> float:  # training wall time summed over every sitting of this run
        return prior_wall + time.time() - start_time

    def save() -> None:
        save_checkpoint(ckpt, {
            "model": q_network.state_dict(), "target": target_network.state_dict(), "optimizer": optimizer.state_dict(),
            "buffer": rb.state_dict(), "frames": int(frames), "updates": int(updates),
            "target_updates": int(target_updates), "curve": [int(x) for x in curve], "stats": json.dumps(stats),
            "config": json.dumps(dataclasses.asdict(cfg)), "wall_time_s": float(elapsed()),
            "env": _env_state(env, rng), "episodes": json.dumps([episode, episode_start]),
            **({"scene_curves": [[int(x) for x in c] for c in scene_curves]} if multi else {})})

    # -- the main loop: act, store, relabel, learn
    bar = Progress(cfg.total_frames, frames, progress, f"{cfg.method} {scene.name} {len(goals)} goals")
    next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    try:
        while frames < cfg.total_frames:
            # epsilon-greedy action (CleanRL's linear schedule, in frames)
            epsilon = linear_schedule(cfg.start_e, cfg.end_e, cfg.exploration_fraction * cfg.total_frames, frames)
            state, goal = env.state.copy(), env.goal.copy()
            explore = rng.random(B) < epsilon
            random_actions = rng.integers(0, NUM_ACTIONS, size=B)
            if explore.all():
                actions = random_actions
            else:
                with torch.no_grad():
                    q = q_network(inputs, torch.from_numpy(state), torch.from_numpy(goal))
                actions = np.where(explore, random_actions, q.argmax(1).numpy())
            next_state = transitions[state, actions]  # detail 3: before any reset
            step = env.step(actions)
            rb.add(state, goal, actions, step.reward, next_state, step.terminated)  # detail 4: terminated only
            frames += B
            record_episodes(curve, frames, int(step.terminated.sum()))
            if multi:
                for k, c in enumerate(scene_curves):
                    record_episodes(c, frames, int(step.terminated[env.scene_of_env == k].sum()))
            stats["episodes"] += int(step.terminated.sum())

            # HER: relabel each episode that ended (detail 6)
            if cfg.use_her:
                for b in range(B):
                    episode[b].append(int(next_state[b]))
                    episode_start[b].append([int(state[b]), int(actions[b])])
                for b in np.flatnonzero(step.terminated | step.truncated):
                    rl = her_relabel(episode[b], cfg.her_k, rng, cfg.her_strategy, her_goal_set)
                    sa = np.asarray(episode_start[b], dtype=np.int64).reshape(-1, 2)[rl.steps]
                    rb.add(sa[:, 0], rl.goals, sa[:, 1], rl.rewards, np.asarray(episode[b])[rl.steps], rl.terminated)
                    stats["relabelled"] += len(rl.steps)
                    episode[b], episode_start[b] = [], []

            # learning: one gradient step per train_frequency frames after learning_starts (detail 5)
            if frames > cfg.learning_starts:
                due = (frames - cfg.learning_starts) // cfg.train_frequency
                while updates < due:
                    loss, old_val = dqn_loss(q_network, target_network, inputs, rb.sample(cfg.batch_size, rng),
                                             cfg.gamma, target_features)
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    updates += 1
                    stats.update(loss=float(loss.detach()), q_values=float(old_val.detach().mean()), updates=updates)
                # the target network, every target_network_frequency frames
                if frames // cfg.target_network_frequency > target_updates:
                    target_updates = frames // cfg.target_network_frequency
                    with torch.no_grad():
                        for t, p in zip(target_network.parameters(), q_network.parameters()):
                            t.copy_(cfg.tau * p + (1.0 - cfg.tau) * t)
                    target_features = encode_table(target_network)
            stats["epsilon"] = epsilon
            bar.update(B, curve)
            if callback is not None:
                callback(frames, stats, q_network)
            if ckpt is not None and (frames >= next_ckpt or frames >= cfg.total_frames):
                save()
                next_ckpt += cfg.checkpoint_every
    finally:
        bar.close()
    per_scene = None
    if multi:
        per_scene = np.array([c + [0] * (len(curve) - len(c)) for c in scene_curves], dtype=np.int64)
    return TrainResult(cfg, q_network, np.asarray(goals), np.array(curve, dtype=np.int64), frames, elapsed(),
                       {**stats, "buffer_bytes": rb.nbytes}, scene if multi else None, per_scene)


def _env_state(env, rng: np.random.Generator) -> dict:
    return {**env_state(env), "rng": json.dumps(rng.bit_generator.state)}


def _load_env_state(env, rng: np.random.Generator, d: dict) -> None:
    load_env_state(env, d)
    rng.bit_generator.state = json.loads(d["rng"])


# ------------------------------------------------------------------ the trained policy

class QPolicy:
    """A trained :class:`GoalQNetwork` as a policy (see :mod:`mgvn.evaluation`): greedy, or epsilon-greedy.

    ``greedy=False`` acts at random with probability ``epsilon`` (default :data:`EVAL_EPSILON`,
    CleanRL's evaluation), which is the "sampling" policy of a result file.
    """

    def __init__(self, net: GoalQNetwork, scene: SceneGraph, greedy: bool = True, epsilon: float = EVAL_EPSILON):
        self.net, self.scene, self.greedy, self.epsilon = net.eval(), scene, greedy, epsilon
        self.inputs = Encoder.preprocess(observation_tensor(scene))

    @classmethod
    def make(cls, net, scene, greedy: bool = True, branch: int | None = None) -> "QPolicy":
        """The runner's policy factory (``branch`` is unused: one network for every scene)."""
        return cls(net, scene, greedy)

    def reset(self, mask: np.ndarray) -> None:
        pass

    @torch.no_grad()
    def q_values(self, states, goals) -> np.ndarray:
        """``(B, 3)``."""
        s = torch.as_tensor(np.asarray(states, dtype=np.int64))
        g = torch.as_tensor(np.asarray(goals, dtype=np.int64))
        return self.net(self.inputs, s, g).numpy()

    def act(self, states, goals, rng: np.random.Generator) -> np.ndarray:
        a = self.q_values(states, goals).argmax(1)
        if self.greedy:
            return a
        explore = rng.random(len(a)) < self.epsilon
        return np.where(explore, rng.integers(0, NUM_ACTIONS, size=len(a)), a)

    def action_probs(self, states, goals) -> np.ndarray:
        """``(B, 3)``: one-hot on the greedy action, mixed with uniform by ``epsilon`` unless greedy."""
        q = self.q_values(states, goals)
        p = np.eye(NUM_ACTIONS)[q.argmax(1)]
        return p if self.greedy else (1 - self.epsilon) * p + self.epsilon / NUM_ACTIONS
