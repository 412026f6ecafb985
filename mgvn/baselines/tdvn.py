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
optimizer                  RMSProp alpha 0.99, eps 0.1 inside the  ``constants.py``
                           root, lr 7e-4; clip norm 40             (TensorFlow's RMSProp)
reward                     binary: 1 at the goal, else 0           Rao et al. Sec. III-A
                                                                   (interpretation); the code:
                                                                   ``SHAPED_REWARD``
=========================  ======================================  ============================

**How the trainer will use it.** TdVN is a learner of its own (no LSTM, no images):
one features table per scene, ``(N, D) float32`` (concatenated with global state ids
for several scenes); per rollout, :func:`history_rows` turns the states visited into
rows of that table, ``table[rows]: (T, B, 4, D)``; the goal's row ``table[goal]:
(G, D)`` is tiled by :meth:`TdVNNet.forward`. Rewards come from :func:`tdvn_reward`, the
returns and losses from :func:`mgvn.a3c.n_step_returns` and :func:`mgvn.a3c.a3c_losses`
(``loss = policy_loss + value_coef * value_loss - ent_coef * entropy``, summed over a
rollout's steps as in the code and divided by the ``B`` environments only, each standing
for one of the code's threads: with RMSProp's epsilon 0.1 the step depends on the loss's
scale), then one clip of the whole gradient and the RMSProp step
(:class:`mgvn.a3c.SharedRMSprop` with ``eps_inside_sqrt=True``).
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from ..nets import NUM_ACTIONS, BranchedLinear, as_route

SHAPED_REWARD = {"goal_reward": 10.0, "step_reward": -0.01, "collision_reward": -0.1}
"""Zhu et al.'s own reward (``scene_loader.py``): ``dataclasses.replace(cfg, **SHAPED_REWARD)``."""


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
    rmsprop_eps: float = 0.1
    """RMSProp epsilon (``RMSP_EPSILON``), added inside the square root as TensorFlow does."""
    eps_inside_sqrt: bool = True
    """TensorFlow's RMSProp, as the code ran (:class:`mgvn.a3c.SharedRMSprop`)."""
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

    @property
    def state_dim(self) -> int:
        """Input of the siamese layer: ``history * feature_dim``."""
        return self.history * self.feature_dim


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
        if goal.dim() == state_history.dim() - 1:
            goal = goal.unsqueeze(-2).expand(*goal.shape[:-1], self.cfg.history, goal.shape[-1])
        h = F.relu(self.fusion(torch.cat([self.embed(state_history), self.embed(goal)], dim=-1)))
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
