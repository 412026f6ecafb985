"""The multigoal actor-critic network of Fig. 2 (Sec. III-B).

======================  =====================================================  ==================
name                    layer                                                  output
======================  =====================================================  ==================
``encoder``             conv 8x8/4, 16 maps, ReLU; conv 4x4/2, 32, ReLU;        ``f_s``, ``f_g``: 256
                        FC 256, ReLU (shared by state and goal: siamese)
``fc_a``                FC 256, ReLU on concat(f_s, f_g)                        ``h_a``: 256
``action_predictor``    FC 64, ReLU, FC 3 (softmax): the InvDM head g_a         logits over a_{t-1}
``lstm``                LSTM 256 on f_s alone                                   ``h_s``: 256
``policy``, ``value``   linear on concat(h_a, h_s)                              3 logits, 1
======================  =====================================================  ==================
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

NUM_ACTIONS = 3


class Encoder(nn.Module):
    """Siamese visual encoder: ``(B, 84, 84, 3) uint8`` (HWC, as the environment gives) ``-> (B, 256)``."""

    def __init__(self, feature_dim: int = 256):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 16, kernel_size=8, stride=4)
        self.conv2 = nn.Conv2d(16, 32, kernel_size=4, stride=2)
        self.fc = nn.Linear(32 * 9 * 9, feature_dim)

    @staticmethod
    def preprocess(images: torch.Tensor) -> torch.Tensor:
        """``(B, 84, 84, 3) uint8`` -> ``(B, 3, 84, 84) float32`` in [0, 1] (channels-last in memory).

        A trainer applies it once to a scene's whole observation table and gathers from the result.
        """
        return images.permute(0, 3, 1, 2).float() * (1.0 / 255.0)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``images``: ``(B, 84, 84, 3) uint8`` as the environment gives them, or already :meth:`preprocess`-ed."""
        x = self.preprocess(images) if images.dtype == torch.uint8 else images
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))
        return F.relu(self.fc(x.flatten(1)))


class MultigoalNet(nn.Module):
    """Fig. 2. Call the parts separately so that acting, MgCl and InvDM reuse features."""

    INITS = ("orthogonal", "pytorch")

    def __init__(self, feature_dim: int = 256, hidden: int = 256, init: str = "orthogonal"):
        super().__init__()
        if init not in self.INITS:
            raise ValueError(f"unknown init {init!r} (choose one of {', '.join(self.INITS)})")
        self.encoder = Encoder(feature_dim)
        self.fc_a = nn.Linear(2 * feature_dim, hidden)
        self.action_predictor = nn.Sequential(nn.Linear(hidden, 64), nn.ReLU(), nn.Linear(64, NUM_ACTIONS))
        self.lstm = nn.LSTMCell(feature_dim, hidden)
        self.policy = nn.Linear(2 * hidden, NUM_ACTIONS)
        self.value = nn.Linear(2 * hidden, 1)
        self.hidden = hidden
        if init == "orthogonal":  # "pytorch" keeps each layer's own default initialisation
            self.reset_parameters()

    def reset_parameters(self) -> None:
        """Orthogonal weights and zero biases, as the OpenAI Baselines / SB3 actor-critics.

        Gain sqrt(2) for the ReLU layers, 0.01 for the policy (near-uniform first policy),
        1 for the value; the LSTM keeps PyTorch's initialisation.
        """
        # DEVIATION: the paper does not state its initialisation. With PyTorch's default (Kaiming
        # uniform, a=sqrt(5)) the encoder's output shrank to ~0.003 and 60-100% of its units died
        # within 50k frames; a synchronous A3C learner on the Bathroom (2 goals, seed 0) had barely
        # left the random level at 300k frames. With this one it took off at 90-100k frames with
        # seeds 0 and 1 (results/diagnostics, book chapter 3; book: How we read the paper, read-init).
        relu = [self.encoder.conv1, self.encoder.conv2, self.encoder.fc, self.fc_a, *self.action_predictor[::2]]
        for layer, gain in [*((m, 2 ** 0.5) for m in relu), (self.policy, 0.01), (self.value, 1.0)]:
            nn.init.orthogonal_(layer.weight, gain)
            nn.init.zeros_(layer.bias)

    def initial_state(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.zeros(batch, self.hidden)
        return z, z.clone()

    def h_a(self, f_s: torch.Tensor, f_g: torch.Tensor) -> torch.Tensor:
        """``h_a(f_s, f_g)``: the goal-dependent ("special") pathway, ``(B, 256)``."""
        return F.relu(self.fc_a(torch.cat([f_s, f_g], dim=-1)))

    def recur(self, f_s: torch.Tensor, lstm_state, reset: torch.Tensor | None = None):
        """One LSTM step on ``f_s``; ``reset: (B,) bool`` zeroes the state where an episode begins."""
        h, c = lstm_state
        if reset is not None:
            keep = (~reset).float().unsqueeze(-1)
            h, c = h * keep, c * keep
        return self.lstm(f_s, (h, c))

    def heads(self, h_a: torch.Tensor, h_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Policy logits ``(..., 3)`` and value ``(...)`` from ``concat(h_a, h_s)``."""
        z = torch.cat([h_a, h_s], dim=-1)
        return self.policy(z), self.value(z).squeeze(-1)

    def invdm_logits(self, f_prev: torch.Tensor, f_next: torch.Tensor) -> torch.Tensor:
        """InvDM (Sec. III-C, Eq. 5): logits of the action that turned view ``x_{t-1}`` into ``x_t``.

        The pair takes the places of (state, goal) in the shared ``h_a`` layer.
        """
        return self.action_predictor(self.h_a(f_prev, f_next))

    def clip_groups(self) -> dict[str, list[nn.Parameter]]:
        """The parameters by which losses train them: both (encoder, ``h_a``), A3C only, InvDM only."""
        return {"shared": [*self.encoder.parameters(), *self.fc_a.parameters()],
                "a3c": [*self.lstm.parameters(), *self.policy.parameters(), *self.value.parameters()],
                "invdm": list(self.action_predictor.parameters())}

    def forward(self, obs: torch.Tensor, goal: torch.Tensor, lstm_state, reset=None):
        """Full step: ``obs, goal: (B, 84, 84, 3) uint8`` -> logits, value, new lstm_state."""
        f_s, f_g = self.encoder(obs), self.encoder(goal)
        h_s, c_s = self.recur(f_s, lstm_state, reset)
        logits, value = self.heads(self.h_a(f_s, f_g), h_s)
        return logits, value, (h_s, c_s)


def count_flops_per_frame(net: MultigoalNet, num_goal_encodings: float = 0.0) -> int:
    """Multiply-adds of one acting step (one state encoding, LSTM, heads), times 2 for FLOPs.

    ``num_goal_encodings`` adds that many goal encodings per frame (0 when goal
    features are cached per rollout).
    """
    conv1 = 20 * 20 * 16 * (3 * 8 * 8)
    conv2 = 9 * 9 * 32 * (16 * 4 * 4)
    fc = 32 * 9 * 9 * 256
    enc = conv1 + conv2 + fc
    h = net.hidden
    rest = 2 * 256 * h + 4 * h * (256 + h) + 2 * h * (NUM_ACTIONS + 1)
    return int(2 * (enc * (1 + num_goal_encodings) + rest))
