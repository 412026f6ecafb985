"""Multigoal co-learning, MgCl (Sec. III-D, Algorithm 1).

While acting for goal ``g``, the rollout may pass through the state of another
goal ``g'``. The MDPs of ``g`` and ``g'`` differ only in the reward, so the same
transitions, cut at that state, form a rollout for ``g'`` with reward 1 and a
terminal there. Its A3C gradients are added to the same update. The samples
are off-policy for ``g'``; the paper applies the on-policy update unchanged,
and so does mgvn.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np


@dataclasses.dataclass(frozen=True)
class Relabelled:
    """One extra rollout for goal ``goal``: the steps ``steps`` of the original, in order.

    ``rewards`` and ``returns`` are ``(len(steps),)``; the last step reaches
    ``goal`` (reward 1, terminal), so ``returns[k] = gamma ** (len - 1 - k)``.
    """

    goal: int
    steps: np.ndarray
    rewards: np.ndarray
    returns: np.ndarray


def relabel_for_goals(next_states: Sequence[int], goals: Sequence[int], dones: Sequence[bool],
                      goal_set: Sequence[int], gamma: float = 0.99) -> list[Relabelled]:
    """Algorithm 1's "train for other goal g'": the extra rollouts of one environment's rollout.

    Arguments (one environment, ``T`` steps):

    - ``next_states: (T,)`` the state reached by the action of step ``t`` (before any reset);
    - ``goals: (T,)`` the goal the agent was acting for at step ``t``;
    - ``dones: (T,)`` True where the episode ended at step ``t`` (the next step starts a new one);
    - ``goal_set``: all goals of the task.

    For every step ``t`` whose ``next_states[t]`` is a goal ``g'`` other than
    ``goals[t]``, the extra rollout for ``g'`` covers the steps from the start of
    the rollout, the start of the episode, or the step after the previous visit
    of ``g'``, whichever is latest, up to ``t``. Rollouts never cross an episode
    boundary (the transition into a reset is not a transition of the MDP).
    """
    next_states = np.asarray(next_states)
    goals = np.asarray(goals)
    dones = np.asarray(dones, dtype=bool)
    T = len(next_states)
    if not (len(goals) == len(dones) == T):
        raise ValueError("next_states, goals and dones must have one length")
    out: list[Relabelled] = []
    goal_set = [int(g) for g in dict.fromkeys(int(g) for g in goal_set)]
    segment_start = 0  # first step of the current episode within this rollout
    last_hit = {g: -1 for g in goal_set}
    for t in range(T):
        s = int(next_states[t])
        if s in last_hit and s != int(goals[t]):
            start = max(segment_start, last_hit[s] + 1)
            steps = np.arange(start, t + 1)
            rewards = np.zeros(len(steps), dtype=np.float32)
            rewards[-1] = 1.0
            returns = (gamma ** np.arange(len(steps))[::-1]).astype(np.float32)
            out.append(Relabelled(s, steps, rewards, returns))
        if s in last_hit:
            last_hit[s] = t
        if dones[t]:
            segment_start = t + 1
            for g in last_hit:
                last_hit[g] = t
    return out
