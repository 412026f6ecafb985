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

With ``branches > 1`` (the multibranch model of Sec. V-C) every fully connected layer
above (the encoder's FC 256, ``fc_a``, both layers of ``action_predictor``, ``policy``
and ``value``) is a :class:`BranchedLinear`: one weight matrix per scene, stacked, and
each sample goes through the branch of its scene. The convolutions and the LSTM stay
shared. Every method that runs a fully connected layer then takes ``scene``: an ``int``
(the whole batch is in that scene) or a ``long`` tensor of the batch's leading shape.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

NUM_ACTIONS = 3


class Route(NamedTuple):
    """Where each sample of a batch sits in the padded per-branch block of :class:`BranchedLinear`.

    Computed once per batch (:func:`route`) and reused by every branched layer the batch
    passes through. ``scene, rank: (n,) long`` (a sample's branch and its place among that
    branch's samples), ``width``: the most samples of one branch, ``shape``: the batch's
    leading shape.
    """

    scene: torch.Tensor
    rank: torch.Tensor
    width: int
    shape: tuple


def route(scene: torch.Tensor, branches: int) -> Route:
    """The :class:`Route` of a batch whose samples are in scenes ``scene: (...) long`` (of ``branches``)."""
    s = scene.reshape(-1)
    if len(s) and (int(s.min()) < 0 or int(s.max()) >= branches):
        raise IndexError(f"scene indices must be in [0, {branches}), got {int(s.min())}..{int(s.max())}")
    one_hot = F.one_hot(s, branches)  # (n, S)
    rank = (one_hot.cumsum(0) - 1).gather(1, s.unsqueeze(1)).squeeze(1)
    return Route(s, rank, int(one_hot.sum(0).max()) if len(s) else 0, tuple(scene.shape))


class BranchedLinear(nn.Module):
    """``branches`` linear layers ``in_features -> out_features`` stacked, one per scene.

    ``weight: (S, in, out)`` (each branch ``y = x @ weight[s] + bias[s]``; stored
    input-major so that the batched product and its gradient run on contiguous
    matrices, 3-4 times faster on a CPU than the transposed layout), ``bias: (S, out)``.
    :meth:`forward` sends every sample
    through the branch of its scene, for the whole batch at once: the samples are
    scattered into a zero-padded ``(S, m, in)`` block (``m``: the most samples of one
    scene), multiplied by the stacked weights in one ``baddbmm``, and gathered back. The
    padding rows are zero and never gathered, so a branch's gradient comes only from the
    samples of its scene; with the scenes evenly represented (the trainer's batches)
    nothing is computed twice.
    """

    def __init__(self, branches: int, in_features: int, out_features: int):
        super().__init__()
        if isinstance(branches, bool) or not isinstance(branches, int) or branches < 1:
            raise ValueError(f"branches must be a positive integer, got {branches!r}")
        self.branches, self.in_features, self.out_features = branches, in_features, out_features
        self.weight = nn.Parameter(torch.empty(branches, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(branches, out_features))
        self.reset_parameters()

    def reset_parameters(self, init=None) -> None:
        """Each branch as :class:`torch.nn.Linear` initialises itself (Kaiming uniform, a = sqrt(5)).

        ``init(w)``, if given, initialises each branch's ``(out, in)`` matrix in place instead
        (e.g. ``nn.init.orthogonal_``), and the biases are zeroed.
        """
        with torch.no_grad():
            for w, b in zip(self.weight, self.bias):
                m = torch.empty(self.out_features, self.in_features)  # nn.Linear's layout, for its fan-in
                if init is None:
                    nn.init.kaiming_uniform_(m, a=5 ** 0.5)
                    bound = 1 / self.in_features ** 0.5
                    nn.init.uniform_(b, -bound, bound)
                else:
                    init(m)
                    nn.init.zeros_(b)
                w.copy_(m.T)

    def forward(self, x: torch.Tensor, scene) -> torch.Tensor:
        """``x: (..., in)`` -> ``(..., out)``; ``scene``: the branch of every sample.

        ``scene`` is an ``int`` (the whole batch in one scene), a ``long`` tensor ``(...)``
        of branch indices, or its :class:`Route` (computed once for several layers).
        """
        if isinstance(scene, int) and not isinstance(scene, bool):  # one scene for the whole batch
            if not 0 <= scene < self.branches:
                raise IndexError(f"scene {scene} out of range: this layer has {self.branches} branches")
            return torch.matmul(x, self.weight[scene]) + self.bias[scene]
        if isinstance(scene, torch.Tensor):
            scene = route(scene, self.branches)
        if not isinstance(scene, Route) or scene.shape != tuple(x.shape[:-1]):
            raise ValueError(f"scene must be an int, or a long tensor (or its Route) of shape {tuple(x.shape[:-1])} "
                             f"(one index per sample), got {type(scene).__name__} {tuple(getattr(scene, 'shape', ()))}")
        s, rank = scene.scene, scene.rank
        x2 = x.reshape(-1, self.in_features)
        padded = x2.new_zeros(self.branches, scene.width, self.in_features).index_put((s, rank), x2)
        y = torch.baddbmm(self.bias.unsqueeze(1), padded, self.weight)  # (S, m, out): every branch at once
        return y[s, rank].reshape(*scene.shape, self.out_features)

    def extra_repr(self) -> str:
        return f"branches={self.branches}, in_features={self.in_features}, out_features={self.out_features}"


def as_route(scene, branches: int):
    """``scene`` as the branched layers take it: a tensor becomes its :class:`Route` (computed once), else as is."""
    return route(scene, branches) if isinstance(scene, torch.Tensor) and branches > 1 else scene


def linear(layer: nn.Module, x: torch.Tensor, scene=None) -> torch.Tensor:
    """``layer(x)`` for a shared :class:`~torch.nn.Linear`, ``layer(x, scene)`` for a :class:`BranchedLinear`."""
    if isinstance(layer, BranchedLinear):
        if scene is None:
            raise ValueError("a multibranch network needs the scene of every sample (scene=...)")
        return layer(x, scene)
    return layer(x)


def _layer(branches: int, in_features: int, out_features: int) -> nn.Module:
    # one branch is the shared model: a plain nn.Linear, drawn from the generator exactly as before
    return nn.Linear(in_features, out_features) if branches == 1 else BranchedLinear(branches, in_features, out_features)


class Encoder(nn.Module):
    """Siamese visual encoder: ``(B, 84, 84, 3) uint8`` (HWC, as the environment gives) ``-> (B, 256)``.

    ``branches > 1``: the FC 256 is a :class:`BranchedLinear` (one per scene); the convolutions are shared.
    """

    def __init__(self, feature_dim: int = 256, branches: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 16, kernel_size=8, stride=4)
        self.conv2 = nn.Conv2d(16, 32, kernel_size=4, stride=2)
        self.fc = _layer(branches, 32 * 9 * 9, feature_dim)

    @staticmethod
    def preprocess(images: torch.Tensor) -> torch.Tensor:
        """``(B, 84, 84, 3) uint8`` -> ``(B, 3, 84, 84) float32`` in [0, 1] (channels-last in memory).

        A trainer applies it once to a scene's whole observation table and gathers from the result.
        """
        return images.permute(0, 3, 1, 2).float() * (1.0 / 255.0)

    @property
    def feature_dim(self) -> int:
        return self.fc.out_features

    def forward(self, images: torch.Tensor, scene=None) -> torch.Tensor:
        """``images``: ``(B, 84, 84, 3) uint8`` as the environment gives them, or already :meth:`preprocess`-ed.

        ``scene``: the branch of each image (an ``int`` or ``(B,) long``); only for ``branches > 1``.
        """
        x = self.preprocess(images) if images.dtype == torch.uint8 else images
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))
        return F.relu(linear(self.fc, x.flatten(1), scene))


class MultigoalNet(nn.Module):
    """Fig. 2. Call the parts separately so that acting, MgCl and InvDM reuse features.

    ``branches``: 1 for the single-branch model (every parameter shared); ``S > 1`` for
    the multibranch model of Sec. V-C, whose fully connected layers have one branch per
    scene (see the module docstring). Then every method below that runs a fully
    connected layer needs ``scene`` (an ``int`` or a ``long`` tensor of the batch shape).
    """

    INITS = ("orthogonal", "pytorch")

    def __init__(self, feature_dim: int = 256, hidden: int = 256, init: str = "orthogonal", branches: int = 1):
        super().__init__()
        if init not in self.INITS:
            raise ValueError(f"unknown init {init!r} (choose one of {', '.join(self.INITS)})")
        if isinstance(branches, bool) or not isinstance(branches, int) or branches < 1:
            raise ValueError(f"branches must be a positive integer, got {branches!r}")
        # INTERPRETATION (Sec. V-C): the multibranch model shares "all parameters ... except the fully
        # connected layers". Fig. 2's fully connected layers are the encoder's FC 256, fc_a (h_a), the
        # InvDM head g_a (FC 64, FC 3) and the policy and value layers: each gets one branch per scene.
        # The two convolutions (generic visual filters) and the LSTM (a recurrent layer, not a fully
        # connected one) are shared by every scene. (book: How we read the paper, read-multibranch)
        self.branches = branches
        self.encoder = Encoder(feature_dim, branches)
        self.fc_a = _layer(branches, 2 * feature_dim, hidden)
        self.action_predictor = nn.Sequential(_layer(branches, hidden, 64), nn.ReLU(), _layer(branches, 64, NUM_ACTIONS))
        self.lstm = nn.LSTMCell(feature_dim, hidden)
        self.policy = _layer(branches, 2 * hidden, NUM_ACTIONS)
        self.value = _layer(branches, 2 * hidden, 1)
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
            if isinstance(layer, BranchedLinear):  # each scene's matrix orthogonal on its own
                layer.reset_parameters(lambda w: nn.init.orthogonal_(w, gain))
                continue
            nn.init.orthogonal_(layer.weight, gain)
            nn.init.zeros_(layer.bias)

    def initial_state(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.zeros(batch, self.hidden)
        return z, z.clone()

    def route(self, scene):
        """``scene`` (``int``, ``long`` tensor or :class:`Route`) ready for every branched layer: compute a
        batch's :class:`Route` once with it and pass that to several calls. ``None`` with one branch."""
        return None if self.branches == 1 else as_route(scene, self.branches)

    def h_a(self, f_s: torch.Tensor, f_g: torch.Tensor, scene=None) -> torch.Tensor:
        """``h_a(f_s, f_g)``: the goal-dependent ("special") pathway, ``(B, 256)``."""
        return F.relu(linear(self.fc_a, torch.cat([f_s, f_g], dim=-1), scene))

    def recur(self, f_s: torch.Tensor, lstm_state, reset: torch.Tensor | None = None):
        """One LSTM step on ``f_s``; ``reset: (B,) bool`` zeroes the state where an episode begins."""
        h, c = lstm_state
        if reset is not None:
            keep = (~reset).float().unsqueeze(-1)
            h, c = h * keep, c * keep
        return self.lstm(f_s, (h, c))

    def heads(self, h_a: torch.Tensor, h_s: torch.Tensor, scene=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Policy logits ``(..., 3)`` and value ``(...)`` from ``concat(h_a, h_s)``."""
        z = torch.cat([h_a, h_s], dim=-1)
        scene = as_route(scene, self.branches)
        return linear(self.policy, z, scene), linear(self.value, z, scene).squeeze(-1)

    def invdm_logits(self, f_prev: torch.Tensor, f_next: torch.Tensor, scene=None) -> torch.Tensor:
        """InvDM (Sec. III-C, Eq. 5): logits of the action that turned view ``x_{t-1}`` into ``x_t``.

        The pair takes the places of (state, goal) in the shared ``h_a`` layer.
        """
        first, relu, last = self.action_predictor
        scene = as_route(scene, self.branches)
        return linear(last, relu(linear(first, self.h_a(f_prev, f_next, scene), scene)), scene)

    def clip_groups(self) -> dict[str, list[nn.Parameter]]:
        """The parameters by which losses train them: both (encoder, ``h_a``), A3C only, InvDM only."""
        return {"shared": [*self.encoder.parameters(), *self.fc_a.parameters()],
                "a3c": [*self.lstm.parameters(), *self.policy.parameters(), *self.value.parameters()],
                "invdm": list(self.action_predictor.parameters())}

    def forward(self, obs: torch.Tensor, goal: torch.Tensor, lstm_state, reset=None, scene=None):
        """Full step: ``obs, goal: (B, 84, 84, 3) uint8`` -> logits, value, new lstm_state."""
        scene = self.route(scene)
        f_s, f_g = self.encoder(obs, scene), self.encoder(goal, scene)
        h_s, c_s = self.recur(f_s, lstm_state, reset)
        logits, value = self.heads(self.h_a(f_s, f_g, scene), h_s, scene)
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
