"""Reference policies and metrics, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mgvn.evaluation import (FRAMES_PER_POINT, RandomPolicy, ShortestPathPolicy, episodes_per_2000_frames,
                             episodes_per_2000_frames_curve, evaluate_episodes, evaluate_frames, mean_path_length,
                             run_frames, spl, success_rate)


def test_episodes_per_2000_frames():
    ends = np.zeros(4000, dtype=bool)
    ends[[10, 500, 1999, 2000, 3999]] = True
    assert FRAMES_PER_POINT == 2000
    assert episodes_per_2000_frames(ends) == 2.5  # 5 episodes in 4000 frames
    assert episodes_per_2000_frames(ends[:1000]) == 4.0  # 2 in 1000
    assert episodes_per_2000_frames([True, False, True], frames=8000) == 0.5
    assert episodes_per_2000_frames(np.zeros(10, bool)) == 0.0
    with pytest.raises(ValueError, match="frames must be positive"):
        episodes_per_2000_frames([])


def test_curve():
    ends = np.zeros(5500, dtype=bool)
    ends[[0, 1999, 2000, 2001, 2002, 5000]] = True  # 2 in the first window, 3 in the second, the tail dropped
    frames, counts = episodes_per_2000_frames_curve(ends)
    np.testing.assert_array_equal(frames, [2000, 4000])
    np.testing.assert_array_equal(counts, [2, 3])
    frames, counts = episodes_per_2000_frames_curve(ends[:1999])
    assert len(frames) == len(counts) == 0


def test_success_rate():
    assert success_rate([True, False, True, True]) == 0.75
    assert success_rate(np.ones(3)) == 1.0
    with pytest.raises(ValueError, match="no episodes"):
        success_rate([])


def test_spl_hand_computed():
    # S * l / max(p, l): 1*4/4, 1*5/10, failure, and a path shorter than l is capped at 1
    assert spl([1, 1, 0, 1], [4, 5, 3, 6], [4, 10, 3, 2]) == pytest.approx((1 + 0.5 + 0 + 1) / 4)
    assert spl([True], [7], [7]) == 1.0
    assert spl([False, False], [3, 4], [3, 4]) == 0.0
    assert spl([True, True], [2, 3], [8, 12]) == pytest.approx(0.25)


@pytest.mark.parametrize("args, match", [(([1], [1, 2], [1]), "one length"), (([], [], []), "non-empty"),
                                         (([1], [-1], [2]), "non-negative"), (([1], [2], [-2]), "non-negative")])
def test_spl_rejects_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        spl(*args)


def test_mean_path_length():
    assert mean_path_length([3, 5, 10]) == 6.0
    assert mean_path_length([3, 5, 10], [True, True, False]) == 4.0
    assert math.isnan(mean_path_length([3, 5], [False, False]))


def test_oracle_reaches_every_goal_in_the_shortest_distance(any_scene):
    goals = any_scene.choose_goals(4, seed=0)
    stats = evaluate_episodes(any_scene, ShortestPathPolicy(any_scene), goals, episodes_per_goal=10, max_steps=300)
    assert stats.success.all() and (stats.length == stats.shortest).all()
    assert stats.spl == 1.0 and stats.success_rate == 1.0
    assert (stats.shortest > 0).all() and (stats.shortest == any_scene.distances[stats.start, stats.goal]).all()
    np.testing.assert_array_equal(np.unique(stats.goal), np.sort(goals))
    s = stats.summary()
    assert s["episodes"] == 40 and s["mean_length"] == pytest.approx(stats.shortest.mean())


def test_oracle_lowers_the_distance_every_step(bathroom):
    policy = ShortestPathPolicy(bathroom)
    rng = np.random.default_rng(0)
    states = rng.integers(0, bathroom.num_states, 500)
    goals = rng.choice(bathroom.goal_candidates, 500)
    far = states != goals
    nxt = bathroom.transitions[states, policy.act(states, goals, rng)]
    d0, d1 = bathroom.distances[states, goals], bathroom.distances[nxt, goals]
    np.testing.assert_array_equal(d1[far], d0[far] - 1)


def test_random_is_far_below_the_oracle(bathroom):
    goals = bathroom.choose_goals(4, seed=0)
    oracle = evaluate_frames(bathroom, ShortestPathPolicy(bathroom), goals, frames=8000, seed=0)
    random = evaluate_frames(bathroom, RandomPolicy(), goals, frames=8000, seed=0)
    # an oracle episode takes ~ the mean shortest distance (about a dozen actions); random takes hundreds
    mean_d = bathroom.distances[:, goals].mean()
    assert oracle == pytest.approx(2000 / mean_d, rel=0.25)
    assert random < 0.1 * oracle
    stats = evaluate_episodes(bathroom, RandomPolicy(), goals, episodes_per_goal=10, max_steps=50)
    assert stats.spl < 0.3 and stats.success_rate < 1.0


def test_run_frames_is_seeded(bathroom):
    goals = bathroom.choose_goals(2)
    a = run_frames(bathroom, RandomPolicy(), goals, 3000, num_envs=8, seed=4)
    b = run_frames(bathroom, RandomPolicy(), goals, 3000, num_envs=8, seed=4)
    assert a.shape == (3000,) and a.dtype == bool
    np.testing.assert_array_equal(a, b)
