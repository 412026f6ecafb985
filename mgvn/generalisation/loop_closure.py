"""Path closed-loop detection (Sec. IV-B, Fig. 4, Eq. 6).

An auxiliary task without any signal from the environment: from the episode's
own memory, label each step by when the agent last stood in the current state,
and train a recurrent head to predict that label from the view and the previous
action. ``L_b = -sum_i b_i log(b_hat_i)`` (Eq. 6), a cross-entropy over four
classes (the paper numbers them 1 to 4; here they are 0 to 3):

=====  ==============================================================  ==================
class  the current state ...                                           paper's label
=====  ==============================================================  ==================
0      was visited before, its last visit fewer than 10 steps ago      1
1      was visited before, its last visit 10 to 100 steps ago          2
2      was visited before, its last visit more than 100 steps ago      3
3      is visited for the first time in this episode                   4
=====  ==============================================================  ==================
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..nets import NUM_ACTIONS

__all__ = ["LOOP_CLASSES", "NUM_LOOP_CLASSES", "NEAR_STEPS", "FAR_STEPS", "loop_closure_labels", "loop_label",
           "LoopClosureTracker", "LoopClosureTable", "LoopClosureHead", "loop_closure_loss", "class_weights"]

LOOP_CLASSES = ("revisit after < 10 steps", "revisit after 10-100 steps", "revisit after > 100 steps",
                "first visit")
NUM_LOOP_CLASSES = 4
NEAR_STEPS, FAR_STEPS = 10, 100  # Sec. IV-B
FIRST_VISIT = 3

# INTERPRETATION (Sec. IV-B): "a state" is the discrete pose (cell and heading), not the image: two poses
# with the same view are different states, and standing still (a blocked move) is a revisit after 1 step.
# The interval is counted in steps since the *last* visit; "between 10 and 100" includes both ends, so a
# gap of 10 is class 1 (paper's 2) and a gap of 100 is class 1, 101 class 2 ("greater than 100"). Turning
# on the spot revisits a state within 4 steps, so class 0 is frequent; the paper's plain cross-entropy is
# the default and loop_closure_loss(class_weights=...) is the remedy on offer
# (book: How we read the paper, read-loop-labels).


def loop_label(gap: int | None) -> int:
    """The class of a step whose state was last visited ``gap`` steps ago (``None``: first visit)."""
    if gap is None:
        return FIRST_VISIT
    if gap < 1:
        raise ValueError(f"a revisit is at least 1 step after the last visit, got gap {gap}")
    return 0 if gap < NEAR_STEPS else 1 if gap <= FAR_STEPS else 2


def loop_closure_labels(states: Sequence[int]) -> np.ndarray:
    """``(T,) int64`` class of each step of one episode, ``states: (T,)`` the state ids it visited.

    Step ``t``'s label looks only at steps ``0..t-1`` (the memory the agent has then), so the
    first step is always a first visit.
    """
    last: dict[int, int] = {}
    out = np.empty(len(states), dtype=np.int64)
    for t, s in enumerate(states):
        s = int(s)
        out[t] = loop_label(t - last[s] if s in last else None)
        last[s] = t
    return out


class LoopClosureTracker:
    """The labels of :func:`loop_closure_labels`, step by step for ``B`` environments at once.

    A trainer calls :meth:`step` with the states its environments are in, and ``reset``
    where an episode began at this step (that state is then a first visit).
    """

    def __init__(self, batch: int):
        self.batch = batch
        self.t = np.zeros(batch, dtype=np.int64)
        self.last: list[dict[int, int]] = [{} for _ in range(batch)]

    def step(self, states: Sequence[int], reset: Sequence[bool] | None = None) -> np.ndarray:
        """``states: (B,)`` -> ``(B,) int64`` labels; ``reset: (B,) bool`` starts a new episode first."""
        out = np.empty(self.batch, dtype=np.int64)
        for b, s in enumerate(states):
            if reset is not None and reset[b]:
                self.last[b], self.t[b] = {}, 0
            s, t = int(s), int(self.t[b])
            out[b] = loop_label(t - self.last[b][s] if s in self.last[b] else None)
            self.last[b][s] = t
            self.t[b] += 1
        return out


class LoopClosureTable:
    """:class:`LoopClosureTracker` without a Python loop: each environment's last visit of every state in one table.

    ``last: (B, N) int64`` holds the episode step at which environment ``b`` last stood in
    state ``s`` (``-1``: not in this episode); ``num_states`` is ``N``, the number of state ids.
    """

    def __init__(self, batch: int, num_states: int):
        self.batch = batch
        self.t = np.zeros(batch, dtype=np.int64)
        self.last = np.full((batch, num_states), -1, dtype=np.int64)
        self._rows = np.arange(batch)

    def step(self, states: np.ndarray, reset: np.ndarray | None = None) -> np.ndarray:
        """``states: (B,)`` -> ``(B,) int64`` labels, as :meth:`LoopClosureTracker.step`."""
        states = np.asarray(states, dtype=np.int64)
        if reset is not None and reset.any():
            self.last[reset] = -1
            self.t[reset] = 0
        last = self.last[self._rows, states]
        gap = self.t - last
        out = np.where(last < 0, FIRST_VISIT, np.where(gap < NEAR_STEPS, 0, np.where(gap <= FAR_STEPS, 1, 2)))
        self.last[self._rows, states] = self.t
        self.t += 1
        return out.astype(np.int64)


def one_hot_actions(prev_action: torch.Tensor) -> torch.Tensor:
    """``(...,) long`` previous actions, ``-1`` where there is none (an episode's first step) -> ``(..., 3)``."""
    return F.one_hot(prev_action.clamp(min=0), NUM_ACTIONS).float() * (prev_action >= 0).unsqueeze(-1).float()


class LoopClosureHead(nn.Module):
    """Fig. 4: LSTM 256 on ``concat(f_s, one_hot(a_{t-1}))``, then FC 128, FC 64 (ReLU), FC 4.

    The target is not an input (Sec. IV-B). :meth:`forward` returns the logits over the four
    classes and ``h_b``, the FC 64 output, which also feeds the policy and value (Fig. 3).
    """

    def __init__(self, feature_dim: int, hidden: int = 256):
        super().__init__()
        self.lstm = nn.LSTMCell(feature_dim + NUM_ACTIONS, hidden)
        self.fc1 = nn.Linear(hidden, 128)
        self.fc2 = nn.Linear(128, 64)
        self.out = nn.Linear(64, NUM_LOOP_CLASSES)
        self.hidden = hidden

    # INTERPRETATION (Sec. IV-B): "the intermediate output will also participate in the final strategy
    # selection and value function estimation" without naming the layer. mgvn passes on the FC 64
    # output: the last layer before the classifier, the most loop-specific, whereas the LSTM's own
    # state is a second memory of the same inputs the policy LSTM already has
    # (book: How we read the paper, read-loop-output).
    def forward(self, f_s: torch.Tensor, prev_action: torch.Tensor, lstm_state):
        """``f_s: (B, D)``, ``prev_action: (B,) long`` (-1: none), ``lstm_state``: ``(h, c)``, each ``(B, 256)``.

        Returns ``logits (B, 4)``, ``h_b (B, 64)`` and the new ``(h, c)``.
        """
        h, c = self.lstm(torch.cat([f_s, one_hot_actions(prev_action)], dim=-1), lstm_state)
        h_b = F.relu(self.fc2(F.relu(self.fc1(h))))
        return self.out(h_b), h_b, (h, c)


def class_weights(labels: np.ndarray | torch.Tensor, num_classes: int = NUM_LOOP_CLASSES) -> torch.Tensor:
    """``(C,)`` inverse-frequency weights (mean 1 over the classes present; 0 for absent ones)."""
    counts = torch.bincount(torch.as_tensor(np.asarray(labels)).reshape(-1), minlength=num_classes).float()
    present = counts > 0
    w = torch.zeros(num_classes)
    w[present] = 1.0 / counts[present]
    return w * (int(present.sum()) / w.sum())


def loop_closure_loss(logits: torch.Tensor, labels: torch.Tensor, valid: torch.Tensor | None = None,
                      class_weights: torch.Tensor | None = None) -> tuple[torch.Tensor, float, int]:
    """Eq. 6 averaged over valid steps: ``(loss, accuracy, number of steps)``.

    ``logits: (..., 4)``, ``labels: (...) long``, ``valid: (...) bool`` (default: all).
    ``class_weights: (4,)`` weights each class's terms (a weighted mean, as
    :func:`torch.nn.functional.cross_entropy`); ``None`` is the paper's plain cross-entropy.
    """
    if valid is None:
        valid = torch.ones(labels.shape, dtype=torch.bool, device=labels.device)
    n = int(valid.sum())
    if n == 0:
        return logits.sum() * 0.0, float("nan"), 0
    lg, lb = logits[valid], labels[valid]
    loss = F.cross_entropy(lg, lb, weight=class_weights)
    return loss, float((lg.argmax(-1) == lb).float().mean()), n
