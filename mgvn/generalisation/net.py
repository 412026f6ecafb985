"""The scene-generalisation network of Fig. 3 (Sec. IV-A), over precomputed features.

The inputs are frozen features (:func:`mgvn.features.scene_features`): ``f_s``
of the current view, ``f_g`` of the goal view, ``D`` each (2048 in the paper,
1280 for EfficientNet-Lite0).

======================  ==========================================================  ===================
name                    layer                                                       output
======================  ==========================================================  ===================
``lstm``, ``fc_1``      LSTM 256 on ``f_s``, FC 128 (ReLU)                           vector 1: 128
``pair``                FC 512, FC 256 (ReLU) on ``concat(f_s, f_g)``                vector 2: 256
``loop`` (optional)     :class:`~.loop_closure.LoopClosureHead` on ``f_s``,         ``h_b``: 64, 4 logits
                        ``a_{t-1}`` (Eq. 6)
``matcher`` (optional)  :class:`~.matching.MatchingHead` on ``pair(f_a, f_b)``      3 logits
                        (Eq. 7)
``action_predictor``    FC 64 (ReLU), FC 3 on ``pair(f_{t-1}, f_t)``: the InvDM     3 logits
(optional)              head (Sec. III-C, Eq. 5)
``policy``, ``value``   linear on ``concat(vector 1, vector 2[, h_b])``              3 logits, 1
======================  ==========================================================  ===================

The five models of Fig. 8 are :data:`VARIANTS`; build one with :func:`build_variant`.

Two ways to run the same equations: :meth:`GeneralisationNet.step` and :meth:`~GeneralisationNet.unroll`
step by step, as the layers read; :meth:`~GeneralisationNet.act` and
:meth:`~GeneralisationNet.unroll_batched` split the first pair layer's weight into its state and
target halves, ``W [f_s; f_g] = W_s f_s + W_g f_g``, so that the target half is computed once per
target (:meth:`~GeneralisationNet.goal_projection`) instead of once per step, and the update runs
every layer that is not recurrent once over all ``T * B`` rows of a rollout. They agree up to the
order of float sums.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from ..nets import NUM_ACTIONS
from .loop_closure import LoopClosureHead, one_hot_actions
from .matching import MatchingHead

__all__ = ["GeneralisationNet", "GoalFree", "Inputs", "RecurrentState", "StateTables", "VARIANTS", "build_variant"]

# The models of Fig. 8 (Sec. V-D): which auxiliary heads each has.
VARIANTS = {
    "a3c": dict(invdm=False, loop=False, matching=False),
    "a3c+invdm": dict(invdm=True, loop=False, matching=False),
    "a3c+loop": dict(invdm=False, loop=True, matching=False),
    "a3c+mapper": dict(invdm=False, loop=False, matching=True),
    "a3c+loop+mapper": dict(invdm=False, loop=True, matching=True),
}


class RecurrentState(NamedTuple):
    """The policy LSTM's ``(h_s, c_s)`` and, with the loop head, its own ``(h_b, c_b)``; each ``(B, 256)``."""

    h_s: torch.Tensor
    c_s: torch.Tensor
    h_b: torch.Tensor | None = None
    c_b: torch.Tensor | None = None


def _keep(x: torch.Tensor | None, reset: torch.Tensor | None):
    return x if x is None or reset is None else x * (~reset).float().unsqueeze(-1)


def _loop_prev_action(prev_action: torch.Tensor | None, reset: torch.Tensor | None) -> torch.Tensor:
    """The loop head's previous actions: ``-1`` (none) where an episode begins; an error if none were given."""
    if prev_action is None:
        raise ValueError("the loop head needs prev_action (B,) long, -1 where there is none")
    return prev_action if reset is None else torch.where(reset, torch.full_like(prev_action, -1), prev_action)


class GeneralisationNet(nn.Module):
    """Fig. 3 over features ``f_s, f_g: (B, D)``; heads switched on by ``invdm``, ``loop``, ``matching``.

    :meth:`step` acts (one step for ``B`` environments); :meth:`unroll` runs a rollout
    ``(T, B)`` for the update. The auxiliary outputs are :meth:`step`'s loop logits (Eq. 6),
    :meth:`matching_logits` (Eq. 7) and :meth:`invdm_logits` (Eq. 5).
    """

    INITS = ("orthogonal", "pytorch")

    def __init__(self, feature_dim: int = 1280, hidden: int = 256, invdm: bool = False, loop: bool = False,
                 matching: bool = False, init: str = "orthogonal"):
        super().__init__()
        if init not in self.INITS:
            raise ValueError(f"unknown init {init!r} (choose one of {', '.join(self.INITS)})")
        self.feature_dim, self.hidden = feature_dim, hidden
        self.lstm = nn.LSTMCell(feature_dim, hidden)
        self.fc_1 = nn.Linear(hidden, 128)
        self.pair_fc1 = nn.Linear(2 * feature_dim, 512)
        self.pair_fc2 = nn.Linear(512, 256)
        # INTERPRETATION (Sec. IV-A, IV-C): the matching module's FC 512 and FC 256 on concat(f_a, f_b) are
        # the very layers that give vector 2 from concat(f_s, f_g), as Fig. 2's InvDM shares h_a (mgvn's
        # reading, read-invdm-wiring): over frozen features a separate matching network could not change
        # the policy at all. The InvDM head of A3C+InvDM sits on the same layers
        # (book: How we read the paper, read-matching-wiring).
        self.loop = LoopClosureHead(feature_dim, hidden) if loop else None
        self.matcher = MatchingHead(256) if matching else None
        self.action_predictor = (nn.Sequential(nn.Linear(256, 64), nn.ReLU(), nn.Linear(64, NUM_ACTIONS))
                                 if invdm else None)
        head_in = 128 + 256 + (64 if loop else 0)
        self.policy = nn.Linear(head_in, NUM_ACTIONS)
        self.value = nn.Linear(head_in, 1)
        if init == "orthogonal":  # "pytorch" keeps each layer's own default initialisation
            self.reset_parameters()

    def reset_parameters(self) -> None:
        """Orthogonal weights, zero biases: gain sqrt(2) for ReLU layers, 0.01 policy, 1 value and classifiers.

        The LSTMs keep PyTorch's initialisation.
        """
        # INTERPRETATION (Sec. IV-A): the paper states no initialisation; this is the one MultigoalNet
        # uses, with which A3C took off where PyTorch's default did not (book: How we read the paper, read-init)
        relu = [self.fc_1, self.pair_fc1, self.pair_fc2]
        linear = [self.policy, self.value]
        if self.loop is not None:
            relu += [self.loop.fc1, self.loop.fc2]
            linear.append(self.loop.out)
        if self.matcher is not None:
            relu.append(self.matcher.fc)
            linear.append(self.matcher.out)
        if self.action_predictor is not None:
            relu.append(self.action_predictor[0])
            linear.append(self.action_predictor[2])
        gains = {**{m: 2 ** 0.5 for m in relu}, **{m: 1.0 for m in linear}, self.policy: 0.01}
        for layer, gain in gains.items():
            nn.init.orthogonal_(layer.weight, gain)
            nn.init.zeros_(layer.bias)

    @property
    def variant(self) -> str:
        flags = dict(invdm=self.action_predictor is not None, loop=self.loop is not None,
                     matching=self.matcher is not None)
        return next((k for k, v in VARIANTS.items() if v == flags), "custom")

    def initial_state(self, batch: int) -> RecurrentState:
        z = torch.zeros(batch, self.hidden)
        if self.loop is None:
            return RecurrentState(z, z.clone())
        return RecurrentState(z, z.clone(), z.clone(), z.clone())

    def pair(self, f_a: torch.Tensor, f_b: torch.Tensor) -> torch.Tensor:
        """``(..., D), (..., D) -> (..., 256)``: FC 512, FC 256 (ReLU) on ``concat(f_a, f_b)``; vector 2 for ``(f_s, f_g)``."""
        return F.relu(self.pair_fc2(F.relu(self.pair_fc1(torch.cat([f_a, f_b], dim=-1)))))

    def goal_projection(self, f_g: torch.Tensor) -> torch.Tensor:
        """``(..., D) -> (..., 512)``: the target half ``W_g f_g`` of the first pair layer (no bias)."""
        return F.linear(f_g, self.pair_fc1.weight[:, self.feature_dim:])

    def pair_projected(self, f_s: torch.Tensor, g_proj: torch.Tensor) -> torch.Tensor:
        """:meth:`pair` of ``(f_s, f_g)`` from ``f_s: (..., D)`` and ``g_proj = goal_projection(f_g): (..., 512)``."""
        x = torch.addmm(self.pair_fc1.bias, f_s.reshape(-1, self.feature_dim),
                         self.pair_fc1.weight[:, :self.feature_dim].t()).view(*f_s.shape[:-1], -1)
        return F.relu(self.pair_fc2(F.relu(x + g_proj)))

    def inputs(self, f_s: torch.Tensor, prev_action: torch.Tensor | None, reset: torch.Tensor | None = None,
               reuse: "Inputs | None" = None) -> "Inputs":
        """The input projections of the layers that read ``f_s: (..., D)``: :class:`Inputs`.

        ``reuse``: the same projections, computed before at the same weights (while acting): they are
        taken as they are, and only their gradients (``dW = dX^T x``, ``db = sum dX``) are computed.
        """
        D = self.feature_dim
        rows = f_s.reshape(-1, D)
        shape = f_s.shape[:-1]

        def proj(inp, weight, bias, k):
            if reuse is None:
                return torch.addmm(bias, inp, weight.t()).view(*shape, -1)
            return _Reused.apply(reuse[k], inp, weight, bias)

        x_loop = None
        if self.loop is not None:
            prev_action = _loop_prev_action(prev_action, reset)
            inp = torch.cat([rows, one_hot_actions(prev_action).reshape(-1, NUM_ACTIONS)], dim=-1)
            x_loop = proj(inp, self.loop.lstm.weight_ih, self.loop.lstm.bias_ih, 2)
        return Inputs(proj(rows, self.lstm.weight_ih, self.lstm.bias_ih, 0),
                      proj(rows, self.pair_fc1.weight[:, :D], self.pair_fc1.bias, 1), x_loop)

    @torch.no_grad()
    def state_tables(self, feats: torch.Tensor) -> "StateTables":
        """Every state's input projections and target projection at the current weights: ``feats: (N, D)`` ->
        :class:`StateTables`, for acting with :meth:`act_from_tables` while the weights stay as they are."""
        D = self.feature_dim
        loop = loop_actions = None
        if self.loop is not None:
            w = self.loop.lstm.weight_ih
            loop = torch.addmm(self.loop.lstm.bias_ih, feats, w[:, :D].t())
            loop_actions = torch.cat([torch.zeros(1, w.shape[0]), w[:, D:].t()])  # row 0: no previous action
        return StateTables(torch.addmm(self.lstm.bias_ih, feats, self.lstm.weight_ih.t()),
                           torch.addmm(self.pair_fc1.bias, feats, self.pair_fc1.weight[:, :D].t()),
                           self.goal_projection(feats), loop, loop_actions)

    @torch.no_grad()
    def act_from_tables(self, tables: "StateTables", states: torch.Tensor, goals: torch.Tensor,
                        prev_action: torch.Tensor | None, state: RecurrentState, reset: torch.Tensor | None = None):
        """:meth:`step` for ``states, goals: (B,)`` row indices of ``tables`` (:meth:`state_tables`): the same outputs
        (up to the order of float sums), with the layers that read the views looked up instead of computed."""
        x_loop = None
        if self.loop is not None:
            prev_action = _loop_prev_action(prev_action, reset)
            x_loop = (tables.loop[states] + tables.loop_actions[prev_action.clamp(min=-1) + 1]).unsqueeze(0)
        x = Inputs(tables.lstm[states].unsqueeze(0), tables.pair[states].unsqueeze(0), x_loop)
        logits, value, loop_logits, state = self._unroll_inputs(x, tables.goal[goals].unsqueeze(0), state,
                                                                None if reset is None else reset.unsqueeze(0))
        return logits[0], value[0], None if loop_logits is None else loop_logits[0], state

    def act(self, f_s: torch.Tensor, g_proj: torch.Tensor, prev_action: torch.Tensor | None, state: RecurrentState,
            reset: torch.Tensor | None = None):
        """:meth:`step` with the target given as ``g_proj = goal_projection(f_g): (B, 512)``; the same outputs,
        and the step's :class:`Inputs` (for :meth:`unroll_batched`'s ``reuse``)."""
        x = self.inputs(f_s, prev_action, reset)
        one = lambda t: None if t is None else t.unsqueeze(0)  # noqa: E731
        logits, value, loop_logits, state = self._unroll_inputs(Inputs(*(one(t) for t in x)), g_proj.unsqueeze(0),
                                                                state, one(reset))
        return logits[0], value[0], None if loop_logits is None else loop_logits[0], state, x

    def unroll_batched(self, f_s: torch.Tensor, g_proj: torch.Tensor, prev_action: torch.Tensor | None,
                       state: RecurrentState, reset: torch.Tensor | None = None, reuse: "Inputs | None" = None,
                       return_goal_free: bool = False):
        """:meth:`unroll` with every layer but the two LSTMs' recurrences run once over the ``T * B`` rows.

        ``f_s: (T, B, D)``, ``g_proj: (T, B, 512)`` (:meth:`goal_projection` of the targets),
        ``prev_action, reset: (T, B)``. The layers that read ``f_s`` (the LSTMs' ``W_ih x + b_ih``,
        the pair layer's state half) are one matrix product over the rollout, or ``reuse``'s
        (:meth:`inputs`); only ``W_hh h_{t-1}`` is stepped. Returns what :meth:`unroll` returns, and with
        ``return_goal_free`` also the rollout's :class:`GoalFree` outputs (for :meth:`heads` on other targets).
        """
        return self._unroll_inputs(self.inputs(f_s, prev_action, reset, reuse), g_proj, state, reset,
                                   return_goal_free)

    def _unroll_inputs(self, x: "Inputs", g_proj: torch.Tensor, state: RecurrentState, reset: torch.Tensor | None,
                       return_goal_free: bool = False):
        h_s, c_s, hs = _lstm_sequence(x.lstm, self.lstm.weight_hh, self.lstm.bias_hh, state.h_s, state.c_s, reset)
        loop_logits, h_b, c_b, hb_out = None, None, None, None
        if self.loop is not None:
            h_b, c_b, hb = _lstm_sequence(x.loop, self.loop.lstm.weight_hh, self.loop.lstm.bias_hh, state.h_b,
                                          state.c_b, reset)
            hb_out = F.relu(self.loop.fc2(F.relu(self.loop.fc1(hb))))
            loop_logits = self.loop.out(hb_out)
        free = GoalFree(F.relu(self.fc_1(hs)), x.pair, hb_out)
        logits, values = self.heads(free, g_proj)
        out = logits, values, loop_logits, RecurrentState(h_s, c_s, h_b, c_b)
        return (*out, free) if return_goal_free else out

    def heads(self, free: "GoalFree", g_proj: torch.Tensor):
        """Policy logits ``(..., 3)`` and value ``(...)`` from the outputs that do not read the target and a
        target's ``g_proj = goal_projection(f_g): (..., 512)``.

        Only vector 2 reads the target (the LSTMs read ``f_s`` alone), so one rollout's :class:`GoalFree`
        serves any target: MgCl's relabelled samples (:func:`~.train.mgcl_samples`) need no second unroll.
        """
        parts = [free.fc, F.relu(self.pair_fc2(F.relu(free.pair_state + g_proj)))]
        if free.loop is not None:
            parts.append(free.loop)  # Sec. IV-B: "the intermediate output will also participate"
        z = torch.cat(parts, dim=-1)
        return self.policy(z), self.value(z).squeeze(-1)

    def step(self, f_s: torch.Tensor, f_g: torch.Tensor, prev_action: torch.Tensor | None, state: RecurrentState,
             reset: torch.Tensor | None = None):
        """One step for ``B`` environments.

        ``f_s, f_g: (B, D)``; ``prev_action: (B,) long``, ``-1`` where none (needed with the loop
        head, else ignored); ``reset: (B,) bool`` zeroes the recurrent state where an episode begins.
        Returns ``logits (B, 3)``, ``value (B,)``, ``loop_logits (B, 4)`` or ``None``, new state.
        """
        h_s, c_s = self.lstm(f_s, (_keep(state.h_s, reset), _keep(state.c_s, reset)))
        parts = [F.relu(self.fc_1(h_s)), self.pair(f_s, f_g)]
        loop_logits, h_b, c_b = None, None, None
        if self.loop is not None:
            prev_action = _loop_prev_action(prev_action, reset)
            loop_logits, hb_out, (h_b, c_b) = self.loop(f_s, prev_action, (_keep(state.h_b, reset),
                                                                           _keep(state.c_b, reset)))
            parts.append(hb_out)  # Sec. IV-B: "the intermediate output will also participate"
        z = torch.cat(parts, dim=-1)
        return self.policy(z), self.value(z).squeeze(-1), loop_logits, RecurrentState(h_s, c_s, h_b, c_b)

    def forward(self, f_s, f_g, prev_action, state, reset=None):
        return self.step(f_s, f_g, prev_action, state, reset)

    def unroll(self, f_s: torch.Tensor, f_g: torch.Tensor, prev_action: torch.Tensor | None, state: RecurrentState,
               reset: torch.Tensor | None = None):
        """:meth:`step` over a rollout: ``f_s, f_g: (T, B, D)``, ``prev_action, reset: (T, B)``.

        Returns ``logits (T, B, 3)``, ``value (T, B)``, ``loop_logits (T, B, 4)`` or ``None``, final state.
        """
        logits, values, loops = [], [], []
        for t in range(f_s.shape[0]):
            lg, v, lp, state = self.step(f_s[t], f_g[t], None if prev_action is None else prev_action[t], state,
                                         None if reset is None else reset[t])
            logits.append(lg), values.append(v), loops.append(lp)
        loop_logits = None if self.loop is None else torch.stack(loops)
        return torch.stack(logits), torch.stack(values), loop_logits, state

    def matching_logits(self, f_a: torch.Tensor, f_b: torch.Tensor) -> torch.Tensor:
        """State-target matching (Sec. IV-C, Eq. 7): ``(n, D), (n, D) -> (n, 3)`` logits of the step-distance class."""
        if self.matcher is None:
            raise ValueError(f"this network ({self.variant}) has no matching head (matching=True)")
        return self.matcher(self.pair(f_a, f_b))

    def invdm_logits(self, f_prev: torch.Tensor, f_next: torch.Tensor) -> torch.Tensor:
        """InvDM (Sec. III-C, Eq. 5): ``(..., D), (..., D) -> (..., 3)`` logits of ``a_{t-1}`` from ``(x_{t-1}, x_t)``.

        Pairs come from :func:`mgvn.invdm.invdm_batch` and the loss from :func:`mgvn.invdm.invdm_loss`.
        """
        if self.action_predictor is None:
            raise ValueError(f"this network ({self.variant}) has no InvDM head (invdm=True)")
        return self.action_predictor(self.pair(f_prev, f_next))


class GoalFree(NamedTuple):
    """The outputs of a step that do not read the target, each ``(..., out)`` (:meth:`GeneralisationNet.heads`).

    ``fc``: vector 1, ``relu(fc_1(h_s))`` (128); ``pair_state``: the state half of the first pair layer with
    its bias, ``W_s f_s + b`` (512); ``loop``: the loop head's ``h_b`` output (64) or ``None``.
    """

    fc: torch.Tensor
    pair_state: torch.Tensor
    loop: torch.Tensor | None = None

    def rows(self, t: torch.Tensor, b: torch.Tensor) -> "GoalFree":
        """The outputs at steps ``t`` of environments ``b`` (index arrays ``(n,)``): each ``(n, out)``."""
        return GoalFree(*(None if x is None else x[t, b] for x in self))


class Inputs(NamedTuple):
    """The input projections of the layers that read ``f_s`` (:meth:`GeneralisationNet.inputs`), each ``(..., out)``.

    ``lstm``: ``W_ih f_s + b_ih`` of the policy LSTM (``4H``); ``pair``: the state half of the
    first pair layer with its bias (512); ``loop``: the loop LSTM's ``W_ih [f_s; a_{t-1}] + b_ih``
    (``4H``) or ``None``.
    """

    lstm: torch.Tensor
    pair: torch.Tensor
    loop: torch.Tensor | None = None


class StateTables(NamedTuple):
    """Each state's projections at fixed weights (:meth:`GeneralisationNet.state_tables`), rows = state ids.

    ``lstm: (N, 4H)`` and ``pair: (N, 512)`` as :class:`Inputs`; ``goal: (N, 512)`` the target half of the first
    pair layer for each state as a target; ``loop: (N, 4H)`` the loop LSTM's ``W_ih f_s + b_ih`` without its
    action columns, which are ``loop_actions: (4, 4H)`` (row 0: no previous action, rows 1-3: actions 0-2).
    """

    lstm: torch.Tensor
    pair: torch.Tensor
    goal: torch.Tensor
    loop: torch.Tensor | None = None
    loop_actions: torch.Tensor | None = None


class _Reused(torch.autograd.Function):
    """``x = inp W^T + b`` known already (computed at these weights): pass it on, and back-propagate as the layer."""

    @staticmethod
    def forward(ctx, x, inp, weight, bias):
        ctx.save_for_backward(inp)
        return x.clone()

    @staticmethod
    def backward(ctx, grad):
        (inp,) = ctx.saved_tensors
        g = grad.reshape(-1, grad.shape[-1])
        return None, None, g.t() @ inp, g.sum(0)


def _lstm_sequence(x_proj: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor, h: torch.Tensor, c: torch.Tensor,
                   reset: torch.Tensor | None):
    """An :class:`~torch.nn.LSTMCell` stepped over ``x_proj = W_ih x + b_ih: (T, B, 4H)`` (gates i, f, g, o).

    ``h, c: (B, H)`` the state before step 0; ``reset: (T, B) bool`` zeroes it before a step.
    Returns the last ``h, c`` and every step's ``h: (T, B, H)``.
    """
    hs = []
    for t in range(x_proj.shape[0]):
        if reset is not None:
            h, c = _keep(h, reset[t]), _keep(c, reset[t])
        i, f, g, o = (x_proj[t] + F.linear(h, w_hh, b_hh)).chunk(4, dim=-1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        hs.append(h)
    return h, c, torch.stack(hs)


def build_variant(name: str, feature_dim: int = 1280, hidden: int = 256, init: str = "orthogonal") -> GeneralisationNet:
    """One of the five models of Fig. 8 by name (a key of :data:`VARIANTS`)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; choose one of {', '.join(VARIANTS)}")
    return GeneralisationNet(feature_dim, hidden, init=init, **VARIANTS[name])
