"""The exercise checkers accept the reference and reject typical mistakes."""

import numpy as np
import pytest
import torch

from mgvn import exercises
from mgvn.a3c import a3c_losses, n_step_returns
from mgvn.evaluation import spl
from mgvn.mgcl import relabel_for_goals


def test_checkers_accept_the_reference():
    assert "agree" in exercises.check_n_step_returns(
        lambda r, d, v, g: n_step_returns(torch.tensor(r), torch.tensor(d), torch.tensor(v), g).numpy())
    assert "agree" in exercises.check_a3c_losses(a3c_losses)
    assert "agree" in exercises.check_relabel(relabel_for_goals)
    assert "agree" in exercises.check_spl(spl)


def test_returns_that_ignore_episode_ends_are_rejected():
    def no_reset(r, d, v, g):
        out, R = np.zeros_like(r), v
        for t in reversed(range(len(r))):
            R = r[t] + g * R
            out[t] = R
        return out

    with pytest.raises(AssertionError, match="case 0"):
        exercises.check_n_step_returns(no_reset)


def test_relabelling_across_episode_boundaries_is_rejected():
    def crosses(nxt, goals, dones, goal_set, gamma):
        out = []
        for t, s in enumerate(nxt):
            if s in goal_set and s != goals[t]:
                steps = np.arange(0, t + 1)
                out.append((s, steps, np.eye(1, len(steps), len(steps) - 1)[0], gamma ** steps[::-1]))
        return out

    with pytest.raises(AssertionError):
        exercises.check_relabel(crosses)


def test_spl_without_the_success_indicator_is_rejected():
    with pytest.raises(AssertionError):
        exercises.check_spl(lambda s, l, p: float(np.mean(l / np.maximum(np.maximum(p, l), 1))))


def test_losses_with_a_differentiated_sign_error_are_rejected():
    def wrong(logits, values, actions, returns):
        pl, vl, ent = a3c_losses(logits, values, actions, returns)
        return -pl, vl, ent

    with pytest.raises(AssertionError, match="policy_loss"):
        exercises.check_a3c_losses(wrong)
