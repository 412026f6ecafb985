"""Hindsight experience replay, HER (Andrychowicz et al. 2017), on this task; and a goal-env view for Stable-Baselines3.

An episode that never reached its goal still reached other states. HER stores each of
its transitions again with goals taken from what the episode achieved later
("future" strategy), so that the sparse reward of the task is met in the replayed
data. Here the states are indices into the observation table, so relabelling is
index arithmetic over an episode's arrays (:func:`her_relabel`); the DQN trainer
(:mod:`mgvn.baselines.dqn`, ``method="dqn+her"``) calls it when an episode ends.

Choices, each a difference to some HER code:

1. **Which reached states may serve as goals.** Only the scene's *goal candidates*
   (``scene.goal_candidates``, ``her_goals="candidates"``, the default): the views with
   enough content that the environment ever asks for as goals (Sec. V; the same set
   :meth:`~mgvn.scenes.graph.SceneGraph.choose_goals` and MgCl draw from). A view of a
   blank wall is shared, nearly pixel for pixel, by many poses; as a goal it would ask
   the network for a value at one of several states it cannot tell apart, and it is a
   goal the agent is never given. ``her_goals="any"`` relabels with every reached
   view, as Andrychowicz et al. and SB3 do.
2. **"future" among the qualifying steps.** A relabelled goal of step ``t`` is the state
   reached at a step ``j >= t`` of the same episode (``j = t`` included, as in the HER
   paper and SB3: the transition's own next state), drawn uniformly among those ``j``
   whose state qualifies as a goal; ``k`` draws per step, with replacement. A step with
   no qualifying future state gets none.
3. **The terminal of a relabelled transition** is ``next_state == goal``: the episode for
   the virtual goal ends where it is reached. SB3's ``HerReplayBuffer`` keeps the
   original ``done``, so its targets bootstrap past a virtual goal.
4. A truncated episode (the step cap) is relabelled like any other: its transitions are
   real transitions, only the episode stopped.

``GoalNavigationEnv`` is the environment in gymnasium-robotics' goal-env form
(``observation`` / ``achieved_goal`` / ``desired_goal`` and a vectorised
``compute_reward``), which Stable-Baselines3's ``DQN`` with ``HerReplayBuffer`` trains on
(tests/test_dqn.py). SB3 relabels with any achieved view (it cannot filter by goal
candidates) and compares images: two poses with one view count as the same goal there.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from gymnasium import spaces

from ..envs import NavigationEnv

HER_STRATEGIES = ("future", "final")
HER_GOALS = ("candidates", "any")


class Relabelled(NamedTuple):
    """HER's extra transitions of one episode, each ``(M,)``: step ``steps[i]`` again, for goal ``goals[i]``."""

    steps: np.ndarray  # int64: index of the original transition in the episode
    goals: np.ndarray  # int64: the new goal (a state reached at step steps[i] or later)
    rewards: np.ndarray  # float32: 1 where the step's next state is the new goal
    terminated: np.ndarray  # bool: the same (the episode for the new goal ends there)


def her_relabel(next_states: Sequence[int], k: int, rng: np.random.Generator, strategy: str = "future",
                goal_candidates: Sequence[int] | None = None) -> Relabelled:
    """Relabel one finished (or truncated) episode of ``T`` transitions.

    ``next_states: (T,)``: the state each action of the episode led to (before any reset).
    ``strategy="future"``: ``k`` goals per step ``t``, each the next state of a step
    ``j >= t`` drawn uniformly among the qualifying ones; ``"final"``: one goal per step
    ``t``, the last qualifying state reached (at ``j >= t``). ``goal_candidates``: the
    states that may serve as goals (``None``: any state).
    Steps come out in order, the ``k`` draws of a step together.
    """
    if strategy not in HER_STRATEGIES:
        raise ValueError(f"unknown HER strategy {strategy!r} (choose one of {', '.join(HER_STRATEGIES)})")
    next_states = np.asarray(next_states, dtype=np.int64)
    T = len(next_states)
    qualifies = np.ones(T, bool) if goal_candidates is None else np.isin(next_states, np.asarray(goal_candidates))
    where = np.flatnonzero(qualifies)  # (Q,) steps whose next state may be a goal, in order
    first = np.searchsorted(where, np.arange(T))  # where[first[t]:] are the qualifying steps j >= t
    n_future = len(where) - first  # (T,)
    if strategy == "final":
        steps = np.flatnonzero(n_future > 0)
        picked = np.full(len(steps), len(where) - 1)
    else:
        steps = np.repeat(np.flatnonzero(n_future > 0), k)
        picked = first[steps] + np.minimum((rng.random(len(steps)) * n_future[steps]).astype(np.int64),
                                           n_future[steps] - 1)
    goals = next_states[where[picked]] if len(steps) else np.zeros(0, np.int64)
    hit = next_states[steps] == goals
    return Relabelled(steps.astype(np.int64), goals.astype(np.int64), hit.astype(np.float32), hit)


class GoalNavigationEnv(NavigationEnv):
    """:class:`~mgvn.envs.NavigationEnv` as a goal-conditioned env (gymnasium-robotics' ``GoalEnv`` form).

    ## Observation Space
    ``Dict(observation, achieved_goal, desired_goal)``, each ``Box(0, 255, (84, 84, 3), uint8)``:
    the view, the view again (what is achieved is where the agent stands) and the goal's view.

    ## Rewards
    1.0 when the goal is reached, as :class:`NavigationEnv`. ``compute_reward(achieved_goal,
    desired_goal, info)`` gives the same for batches of images ``(..., 84, 84, 3)``: 1.0 where
    the two images are equal (HER's relabelled reward).

    The other sections are :class:`NavigationEnv`'s; ``max_episode_steps`` is best set
    small (a ``TimeLimit``) for HER, which relabels only finished episodes.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        image = self.observation_space["observation"]
        self.observation_space = spaces.Dict({"observation": image, "achieved_goal": image, "desired_goal": image})

    def _obs(self):
        o = self.scene.observations
        return {"observation": o[self.state].copy(), "achieved_goal": o[self.state].copy(),
                "desired_goal": o[self.goal].copy()}

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray | float:
        """1.0 where ``achieved_goal`` and ``desired_goal`` are the same image; ``(...)`` for ``(..., H, W, 3)``."""
        a, d = np.asarray(achieved_goal), np.asarray(desired_goal)
        same = np.all(a == d, axis=(-3, -2, -1))
        return same.astype(np.float32) if same.ndim else float(same)
