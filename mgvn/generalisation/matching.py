"""State-target matching, "Mapper" in Fig. 8 (Sec. IV-C, Fig. 5, Eq. 7).

Another auxiliary task without any signal from the environment: take two
states of one episode and predict how many steps apart the episode visited
them. ``L_c = -sum_i c_i log(c_hat_i)`` (Eq. 7), a cross-entropy over three
classes (the paper numbers them 1 to 3; here 0 to 2):

=====  ===============================  =============
class  step distance ``d`` in episode   paper's label
=====  ===============================  =============
0      ``d < 10``                       1
1      ``10 <= d < 30``                 2
2      ``d >= 30``                      3
=====  ===============================  =============

The network is ``concat(f_a, f_b)`` -> FC 512 -> FC 256 -> FC 64 -> 3. In
:class:`~mgvn.generalisation.net.GeneralisationNet` the FC 512 and FC 256 are
the pair layers that give the policy its "vector 2" from ``(f_s, f_g)``;
:class:`MatchingHead` is the FC 64 and the classifier on top of them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["MATCH_BOUNDS", "NUM_MATCH_CLASSES", "matching_label", "matching_labels", "sample_matching_pairs",
           "MatchingHead", "matching_loss"]

MATCH_BOUNDS = (10, 30)  # Sec. IV-C
NUM_MATCH_CLASSES = 3


def matching_labels(distance_steps) -> np.ndarray:
    """Vectorised :func:`matching_label`: ``(...) int`` distances -> ``(...) int64`` classes."""
    d = np.asarray(distance_steps)
    if (d < 0).any():
        raise ValueError("step distances are non-negative")
    return np.searchsorted(np.array(MATCH_BOUNDS), d, side="right").astype(np.int64)


def matching_label(distance_steps: int) -> int:
    """The class of two states ``distance_steps`` apart in their episode: 0 (< 10), 1 (10 to 29), 2 (>= 30)."""
    return int(matching_labels(distance_steps))


# INTERPRETATION (Sec. IV-C): "the two states sampled from the same episode" without saying how.
# Pairs drawn uniformly from a long episode are nearly all class 2 (in 1000 steps, 94% of pairs are
# 30 or more apart), so by default a pair's class is drawn uniformly from the classes the episode can
# hold, its distance uniformly within that class, its first step uniformly where that distance fits,
# and the two states are swapped with probability 1/2; d = 0 (the same state twice, "maybe the same
# state") is allowed. balanced=False draws the two steps uniformly and independently
# (book: How we read the paper, read-matching-pairs).
def sample_matching_pairs(states: Sequence[int], num_pairs: int, rng: np.random.Generator,
                          balanced: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``num_pairs`` pairs from one episode's ``states: (T,)``: ``(state_a, state_b, labels)``, each ``(num_pairs,)``.

    Labels are by the distance of the two *steps* in the episode (Sec. IV-C), so a state seen
    again 40 steps later pairs with itself as class 2.
    """
    states = np.asarray(states, dtype=np.int64)
    T = len(states)
    if T == 0:
        raise ValueError("an episode needs at least one step")
    if balanced:
        edges = [0, *MATCH_BOUNDS, T]  # class k holds distances [edges[k], edges[k+1]) cut to [0, T)
        lo = np.array(edges[:-1])
        hi = np.minimum(np.array(edges[1:]), T)
        possible = np.flatnonzero(lo < hi)
        k = rng.choice(possible, size=num_pairs)
        d = rng.integers(lo[k], hi[k])
        i = rng.integers(0, T - d)
        j = i + d
        swap = rng.random(num_pairs) < 0.5
        i, j = np.where(swap, j, i), np.where(swap, i, j)
    else:
        i, j = rng.integers(0, T, size=num_pairs), rng.integers(0, T, size=num_pairs)
    return states[i], states[j], matching_labels(np.abs(i - j))


class MatchingHead(nn.Module):
    """FC 64 (ReLU) -> FC 3 on the 256-D output of the pair layers (FC 512, FC 256 on ``concat(f_a, f_b)``)."""

    def __init__(self, in_features: int = 256):
        super().__init__()
        self.fc = nn.Linear(in_features, 64)
        self.out = nn.Linear(64, NUM_MATCH_CLASSES)

    def forward(self, h_pair: torch.Tensor) -> torch.Tensor:
        """``h_pair: (..., 256)`` -> logits ``(..., 3)``."""
        return self.out(F.relu(self.fc(h_pair)))


def matching_loss(logits: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Eq. 7 averaged over the pairs: ``(loss, accuracy)``; ``logits: (n, 3)``, ``labels: (n,) long``."""
    if len(labels) == 0:
        return logits.sum() * 0.0, float("nan")
    return F.cross_entropy(logits, labels), float((logits.argmax(-1) == labels).float().mean())
