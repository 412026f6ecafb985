"""The exercise checkers accept the reference and reject typical mistakes."""

import numpy as np
import pytest
import torch

from mgvn import exercises
from mgvn.a3c import a3c_losses, n_step_returns
from mgvn.evaluation import spl
from mgvn.experiments import frames_to_reach
from mgvn.mgcl import relabel_for_goals


def test_checkers_accept_the_reference():
    assert "agree" in exercises.check_n_step_returns(
        lambda r, d, v, g: n_step_returns(torch.tensor(r), torch.tensor(d), torch.tensor(v), g).numpy())
    assert "agree" in exercises.check_a3c_losses(a3c_losses)
    assert "agree" in exercises.check_relabel(relabel_for_goals)
    assert "agree" in exercises.check_spl(spl)
    assert "agree" in exercises.check_frames_to_reach(frames_to_reach)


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


def test_frames_to_reach_without_smoothing_is_rejected():
    def unsmoothed(result, fraction):
        c = np.asarray(result["curve"])
        hit = np.flatnonzero(c >= fraction * result["final_eval"]["oracle"]["episodes_per_2000_frames"])
        return int(result["curve_frames"][hit[0]]) if len(hit) else None

    with pytest.raises(AssertionError, match="case 0"):
        exercises.check_frames_to_reach(unsmoothed)


def test_frames_to_reach_that_counts_a_partly_filled_window_is_rejected():
    def whole_curve(result, fraction):
        from mgvn.experiments import smooth_curve
        c = smooth_curve(result["curve"], 5)
        frames = np.asarray(result["curve_frames"])[len(result["curve"]) - len(c):]
        hit = np.flatnonzero(c >= fraction * result["final_eval"]["oracle"]["episodes_per_2000_frames"])
        return int(frames[hit[0]]) if len(hit) else None

    with pytest.raises(AssertionError, match="case 3"):
        exercises.check_frames_to_reach(whole_curve)
