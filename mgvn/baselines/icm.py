"""Intrinsic curiosity module, ICM (Pathak et al. 2017): a baseline of Fig. 7 (Sec. V-C).

ICM adds a curiosity bonus to the environment's reward: how badly a learned forward
model predicts the next view, measured in a learned feature space (Pathak et al.,
Sec. 2, Eq. 2-7). An encoder ``phi`` maps a view to features; an inverse model
``g(phi_t, phi_{t+1})`` predicts the action taken between two views (Eq. 2-3), which
makes ``phi`` keep what the agent's actions change; a forward model ``f(phi_t, a_t)``
predicts ``phi_{t+1}`` (Eq. 4-5), and its error is the bonus ``r_int`` (Eq. 6): large on
transitions the agent has not learned yet, shrinking as they become familiar.

Pathak et al. give the settings in their code (``noreward-rl``: ``src/constants.py``,
``src/model.py``, ``src/a3c.py``); Rao et al. give none for their ICM baseline.

================================  =====================================  ==============================
setting                           value                                  source (Pathak et al.'s code)
================================  =====================================  ==============================
intrinsic scale eta (Eq. 6)       0.01                                   ``PREDICTION_BETA``
forward-loss weight beta (Eq. 7)  0.2 (inverse: 0.8)                     ``FORWARD_LOSS_WT``
ICM loss against the policy's     x 10 (lambda = 0.1 in Eq. 7)           ``PREDICTION_LR_SCALE``
encoder phi                       4 x (conv 3x3 stride 2, 32 maps, ELU)  ``universeHead``
input                             42x42 grey in [0, 1] -> phi: 288       ``_process_frame42``, wrappers
inverse model g                   FC 256 ReLU on (phi_t, phi_t+1), FC 3  ``StateActionPredictor``
forward model f                   FC 256 ReLU on (phi_t, one-hot a),     ``StateActionPredictor``
                                  FC 288
forward loss, bonus               0.5 x squared error, summed over phi   ``forwardloss`` (mean x 288)
ICM's optimizer                   Adam, lr 1e-4; its gradient clipped    ``LEARNING_RATE``,
                                  to norm 40 on its own                  ``GRAD_NORM_CLIP``
reward                            r_ext + r_int, clipped to [-1, 1]      ``process_rollout``,
                                                                         ``REWARD_CLIP``
policy's rollout, entropy         20 steps (here: t_max 5), 0.01         ``ROLLOUT_MAXLEN``,
                                                                         ``ENTROPY_BETA``
================================  =====================================  ==============================

**How the loss weight acts.** Pathak et al.'s Eq. 7 minimises
``-lambda E[sum r] + (1 - beta) L_I + beta L_F``, lambda = 0.1. The code implements
lambda by multiplying the ICM loss by ``PREDICTION_LR_SCALE = 10`` instead (its comment:
"scale lr of predictor"). The ICM and the policy share no parameter, each gradient is
clipped on its own and one Adam steps both; Adam divides each parameter's step by its own
gradient scale, so the factor 10 does not make the ICM learn 10 times faster: what it
changes is how often the ICM's gradient reaches the clip at 40. ``ICMConfig.icm_coef``
keeps it, so the trainer can reproduce that.

**How the trainer uses it** (``A3CConfig(method="icm")``, :meth:`mgvn.a3c.Learner.curiosity`;
a rollout of ``t_max`` steps of every environment; nothing here depends on the trainer). The policy is Rao et al.'s goal-dependent A3C
network (Fig. 2, no InvDM, no MgCl) with its settings (``t_max = 5``, not the code's 20
steps), so that ICM differs from the A3C baseline of Fig. 7 by the bonus alone.

1. Act as A3C does. Every step records ``states``, ``actions`` and ``reached`` (the view
   each action led to, *before* an episode's reset), so ``(obs[states[t]], actions[t],
   obs[reached[t]])`` is a true transition at every step, the one that reached the goal
   included.
2. ``r_int = intrinsic_reward(icm, obs[states], obs[reached], actions, cfg.eta)`` (the trainer
   gets it and step 4's losses from one pass, :func:`rollout_losses`):
   computed without gradient on the ``T * B`` transitions flattened, then viewed as
   ``(T, B)``, with the ICM as it was while acting (the weights change only in the
   update, so computing it once per rollout equals computing it per step).
3. ``rewards = combined_reward(rollout.rewards, r_int, cfg.reward_clip)``; the n-step
   returns and the A3C loss (Eq. 1-4 of Rao et al.) are computed from these as usual.
4. ``inverse_loss, forward_loss = icm_losses(icm, obs[states], obs[reached], actions)`` on
   the same transitions, with gradients; ``loss_icm = icm_loss(inverse_loss, forward_loss,
   cfg)``.
5. The A3C loss trains only the policy network, ``loss_icm`` only the ICM (disjoint
   parameters: the bonus carries no gradient into the policy, the actions none into the
   ICM). Each gradient is clipped on its own (the ICM's at ``cfg.max_grad_norm``) and
   stepped; the ICM with its own optimizer: Adam at ``cfg.lr`` in the code; here the
   trainer's RMSProp at ``cfg.lr`` with statistics of its own
   (:func:`mgvn.a3c.make_icm_optimizer`), which also divides each parameter's step by
   its gradient scale.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from ..nets import NUM_ACTIONS


@dataclasses.dataclass(frozen=True)
class ICMConfig:
    """The ICM's settings; defaults are those of Pathak et al.'s code (module docstring)."""

    eta: float = 0.01
    """Scale of the intrinsic reward, ``r_int = eta / 2 * ||f(phi_t, a_t) - phi_{t+1}||^2``
    (Pathak et al. Eq. 6; ``PREDICTION_BETA`` in their code)."""
    beta: float = 0.2
    """Weight of the forward loss; the inverse loss gets ``1 - beta`` (Eq. 7; ``FORWARD_LOSS_WT``)."""
    icm_coef: float = 10.0
    """Factor on the ICM loss, ``icm_coef * ((1 - beta) L_I + beta L_F)``, against the policy's
    loss with factor 1: ``1 / lambda`` of Eq. 7 (lambda = 0.1; ``PREDICTION_LR_SCALE``)."""
    obs_size: int = 42
    """Views are averaged down from 84x84 to ``obs_size`` x ``obs_size`` (the code's 42x42)."""
    grey: bool = True
    """Average the colour channels into one grey channel, as the code's preprocessing does."""
    channels: int = 32
    """Feature maps of each of the encoder's four convolutions (``universeHead``)."""
    hidden: int = 256
    """Units of the inverse and of the forward model's hidden layer."""
    forward_grad_to_features: bool = True
    """Let the forward loss train the encoder, as the code does (no gradient stopped). False
    stops it there, so only the inverse loss shapes ``phi`` (module docstring of :class:`ICM`)."""
    reward_clip: float | None = 1.0
    """Clip ``r_ext + r_int`` to ``[-reward_clip, reward_clip]`` (``REWARD_CLIP``; the code clips
    when its environment wrappers are on, as in its ``--default`` runs); ``None``: no clip."""
    lr: float = 1e-4
    """Learning rate of the ICM's Adam (``LEARNING_RATE``)."""
    max_grad_norm: float = 40.0
    """The ICM's gradient is clipped to this norm on its own (``GRAD_NORM_CLIP``)."""

    @property
    def in_channels(self) -> int:
        return 1 if self.grey else 3

    @property
    def feature_dim(self) -> int:
        """Length of ``phi``: four stride-2 convolutions with padding 1 halve the side, rounding up."""
        side = self.obs_size
        for _ in range(4):
            side = (side + 1) // 2
        return self.channels * side * side


def _normalized_columns_(weight: torch.Tensor, std: float) -> None:
    """Gaussian weights rescaled so each output unit's incoming weights have norm ``std`` (the code's init)."""
    with torch.no_grad():
        weight.normal_()
        weight.mul_(std / weight.norm(dim=1, keepdim=True))


class ICM(nn.Module):
    """Encoder ``phi``, inverse model ``g`` and forward model ``f`` (Pathak et al. Sec. 2.2, Fig. 2).

    ``phi``: four convolutions 3x3, stride 2, padding 1, ``cfg.channels`` maps, ELU, on the
    preprocessed view (:meth:`preprocess`) -> ``(B, cfg.feature_dim)`` (288 for 42x42).
    ``g``: FC ``hidden`` ReLU on ``concat(phi_t, phi_{t+1})``, then FC -> 3 action logits.
    ``f``: FC ``hidden`` ReLU on ``concat(phi_t, one_hot(a_t))``, then FC -> ``phi_{t+1}``.

    Both losses train ``phi`` in Pathak et al.'s code: the inverse loss, which makes it
    keep what the actions change, and the forward loss, which alone would be minimised by
    features that do not change at all (a constant ``phi`` predicts itself perfectly and
    the bonus vanishes everywhere). The inverse loss (weight 0.8) holds that collapse off;
    Burda et al. (2019, "Large-scale study of curiosity-driven learning") stop the forward
    loss's gradient at the features instead: ``forward_grad_to_features=False``.
    """

    def __init__(self, cfg: ICMConfig = ICMConfig(), num_actions: int = NUM_ACTIONS):
        super().__init__()
        self.cfg, self.num_actions = cfg, num_actions
        convs, c = [], cfg.in_channels
        for _ in range(4):
            convs += [nn.Conv2d(c, cfg.channels, kernel_size=3, stride=2, padding=1), nn.ELU()]
            c = cfg.channels
        self.phi = nn.Sequential(*convs, nn.Flatten())
        d = cfg.feature_dim
        self.inverse = nn.Sequential(nn.Linear(2 * d, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, num_actions))
        self.forward_model = nn.Sequential(nn.Linear(d + num_actions, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, d))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """As the code: convolutions Glorot-uniform, linear layers normalized columns (norm 0.01), biases 0."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                _normalized_columns_(m.weight, 0.01)
                nn.init.zeros_(m.bias)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, 84, 84, 3) uint8`` views -> ``(B, C, obs_size, obs_size) float32`` in [0, 1].

        Grey is the plain mean of the three channels and the downsampling an average over
        pixel blocks (2x2 for 84 -> 42), as the code's channel mean and mipmapped resize.
        """
        # DEVIATION: one view, not the four stacked frames of Pathak et al.'s VizDoom wrapper: this
        # world is deterministic and a view fixes the pose (up to look-alike views), so one view
        # is the state, as it is for the policy (Rao et al. Sec. III-A). The 42x42 grey input is
        # kept, so the encoder, its 288 features and the constants tuned on them stay the code's.
        # (book: How we read the paper, read-icm-input)
        x = images.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        if self.cfg.grey:
            x = x.mean(dim=1, keepdim=True)
        return F.adaptive_avg_pool2d(x, self.cfg.obs_size)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """``phi``: ``(B, 84, 84, 3) uint8`` (or already :meth:`preprocess`-ed) -> ``(B, feature_dim)``."""
        x = self.preprocess(images) if images.dtype == torch.uint8 else images
        return self.phi(x)

    def inverse_logits(self, phi_t: torch.Tensor, phi_tp1: torch.Tensor) -> torch.Tensor:
        """``g``: logits ``(B, 3)`` of the action that led from ``phi_t`` to ``phi_tp1`` (Eq. 2)."""
        return self.inverse(torch.cat([phi_t, phi_tp1], dim=-1))

    def predict_next(self, phi_t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``f``: the predicted ``phi_{t+1}``, ``(B, feature_dim)``, from ``phi_t`` and ``actions: (B,) long``
        (Eq. 4). The action goes in one-hot, as a constant: no gradient reaches the policy through it."""
        a = F.one_hot(actions, self.num_actions).to(phi_t.dtype)
        return self.forward_model(torch.cat([phi_t, a], dim=-1))


def forward_error(icm: ICM, phi_t: torch.Tensor, phi_tp1: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``0.5 * ||f(phi_t, a_t) - phi_{t+1}||^2`` per transition, summed over the features: ``(B,)``.

    Pathak et al.'s Eq. 5 and, times ``eta``, Eq. 6. Their code takes the mean over the 288
    features and multiplies it by 288, which is this sum.
    """
    return 0.5 * (icm.predict_next(phi_t, actions) - phi_tp1).pow(2).sum(dim=-1)


def icm_losses(icm: ICM, obs_t: torch.Tensor, obs_tp1: torch.Tensor,
               actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(inverse_loss, forward_loss)``, each the mean over the ``B`` transitions (Eq. 3, Eq. 5).

    ``obs_t, obs_tp1: (B, 84, 84, 3) uint8``: the views before and after ``actions: (B,) long``.
    ``inverse_loss``: cross-entropy of ``g``'s logits against the actions taken.
    ``forward_loss``: mean of :func:`forward_error`; it trains ``phi`` too unless
    ``icm.cfg.forward_grad_to_features`` is False.
    """
    phi = icm.features(torch.cat([obs_t, obs_tp1]))
    phi_t, phi_tp1 = phi.chunk(2)
    inverse_loss = F.cross_entropy(icm.inverse_logits(phi_t, phi_tp1), actions)
    if not icm.cfg.forward_grad_to_features:
        phi_t, phi_tp1 = phi_t.detach(), phi_tp1.detach()
    forward_loss = forward_error(icm, phi_t, phi_tp1, actions).mean()
    return inverse_loss, forward_loss


def rollout_losses(icm: ICM, table: torch.Tensor, states: torch.Tensor, next_states: torch.Tensor,
                   actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`icm_losses` and the per-transition :func:`forward_error` of a rollout, encoding each view once.

    ``table: (N, C, 42, 42)``: every view preprocessed (:meth:`ICM.preprocess`); ``states,
    next_states, actions: (B,) long``: the transitions. Most views of a rollout appear twice
    (reached at one step, acted in at the next), so ``phi`` runs on the distinct views only
    and is gathered back: the same values and gradients as :func:`icm_losses`, about half
    the convolutions. Returns ``(inverse_loss, forward_loss, errors)``, ``errors: (B,)`` with
    gradient; ``eta * errors.detach()`` is :func:`intrinsic_reward`.
    """
    views, where = torch.unique(torch.cat([states, next_states]), return_inverse=True)
    phi = icm.phi(table[views])[where]
    phi_t, phi_tp1 = phi.chunk(2)
    inverse_loss = F.cross_entropy(icm.inverse_logits(phi_t, phi_tp1), actions)
    if not icm.cfg.forward_grad_to_features:
        phi_t, phi_tp1 = phi_t.detach(), phi_tp1.detach()
    errors = forward_error(icm, phi_t, phi_tp1, actions)
    return inverse_loss, errors.mean(), errors


def icm_loss(inverse_loss: torch.Tensor, forward_loss: torch.Tensor, cfg: ICMConfig) -> torch.Tensor:
    """The ICM's part of Eq. 7 with the code's scale: ``icm_coef * ((1 - beta) L_I + beta L_F)``."""
    return cfg.icm_coef * ((1 - cfg.beta) * inverse_loss + cfg.beta * forward_loss)


@torch.no_grad()
def intrinsic_reward(icm: ICM, obs_t: torch.Tensor, obs_tp1: torch.Tensor, actions: torch.Tensor,
                     eta: float) -> torch.Tensor:
    """Curiosity bonus ``r_int = eta / 2 * ||f(phi_t, a_t) - phi_{t+1}||^2`` (Eq. 6): ``(B,)``, no gradient.

    ``obs_t, obs_tp1: (B, 84, 84, 3) uint8``, ``actions: (B,) long``. A rollout's ``(T, B)``
    steps go in flattened, and the result is viewed back as ``(T, B)``.
    """
    phi = icm.features(torch.cat([obs_t, obs_tp1]))
    phi_t, phi_tp1 = phi.chunk(2)
    return eta * forward_error(icm, phi_t, phi_tp1, actions)


def combined_reward(extrinsic: torch.Tensor, intrinsic: torch.Tensor, clip: float | None) -> torch.Tensor:
    """``r = r_ext + r_int`` (Pathak et al. Sec. 2), clipped to ``[-clip, clip]`` as the code does; any shape.

    With Rao et al.'s binary reward (1 at the goal, 0 elsewhere) and the clip at 1, the goal
    step is worth 1 and every other step its bonus.
    """
    r = extrinsic + intrinsic
    return r if clip is None else r.clamp(-clip, clip)
