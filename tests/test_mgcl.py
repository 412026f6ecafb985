"""MgCl relabelling (Algorithm 1) on constructed rollouts."""

import numpy as np
import pytest

from mgvn.mgcl import relabel_for_goals

G = 0.9


def _one(next_states, goals, dones, goal_set):
    return relabel_for_goals(next_states, goals, dones, goal_set, gamma=G)


def test_goal_passed_once():
    out = _one([5, 7, 9, 3, 4], [1] * 5, [False] * 5, [1, 9])
    assert len(out) == 1
    r = out[0]
    assert r.goal == 9
    np.testing.assert_array_equal(r.steps, [0, 1, 2])
    np.testing.assert_array_equal(r.rewards, [0, 0, 1])
    np.testing.assert_allclose(r.returns, [G ** 2, G, 1.0])


def test_goal_passed_twice_gives_two_rollouts_the_second_after_the_first_visit():
    out = _one([9, 2, 9, 4, 5], [1] * 5, [False] * 5, [1, 9])
    assert [r.goal for r in out] == [9, 9]
    np.testing.assert_array_equal(out[0].steps, [0])
    np.testing.assert_array_equal(out[1].steps, [1, 2])
    np.testing.assert_allclose(out[1].returns, [G, 1.0])


def test_goal_reached_at_the_last_step():
    out = _one([2, 3, 4, 5, 9], [1] * 5, [False] * 5, [1, 9])
    assert len(out) == 1
    np.testing.assert_array_equal(out[0].steps, [0, 1, 2, 3, 4])
    np.testing.assert_allclose(out[0].returns, G ** np.arange(4, -1, -1))


def test_rollouts_do_not_cross_an_episode_boundary_and_the_own_goal_is_not_relabelled():
    # episode 1 ends at t=1 on its own goal 1; episode 2 (goal 4) passes goal 9 at t=3
    out = _one([2, 1, 6, 9, 3], [1, 1, 4, 4, 4], [False, True, False, False, False], [1, 4, 9])
    assert len(out) == 1
    assert out[0].goal == 9
    np.testing.assert_array_equal(out[0].steps, [2, 3])


def test_several_other_goals_in_one_rollout():
    out = _one([4, 9, 4, 2], [1] * 4, [False] * 4, [1, 4, 9])
    assert [(r.goal, r.steps.tolist()) for r in out] == [(4, [0]), (9, [0, 1]), (4, [1, 2])]


def test_no_other_goal_no_rollout():
    assert _one([2, 3, 5], [1, 1, 1], [False] * 3, [1, 9]) == []


def test_length_mismatch_is_refused():
    with pytest.raises(ValueError):
        relabel_for_goals([1, 2], [1], [False, False], [1, 2])
