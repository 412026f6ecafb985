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


# ---------------------------------------------------------------- more wrong answers, each must be rejected

def _returns_loop(r, d, v, g, mask_after=False):
    out, R = np.zeros_like(r, dtype=float), np.asarray(v, dtype=float)
    for t in reversed(range(len(r))):
        if mask_after:
            R = r[t] + g * R
            out[t] = R
            R = R * (1.0 - d[t])  # off by one: cuts the return *before* step t instead of after it
        else:
            R = r[t] + g * R * (1.0 - d[t])
            out[t] = R
    return out


def test_the_loop_reference_for_returns_is_accepted():
    assert "agree" in exercises.check_n_step_returns(_returns_loop)


def test_returns_masked_one_step_late_are_rejected():
    with pytest.raises(AssertionError, match="case 0"):
        exercises.check_n_step_returns(lambda r, d, v, g: _returns_loop(r, d, v, g, mask_after=True))


def test_returns_without_the_bootstrap_are_rejected():
    with pytest.raises(AssertionError):
        exercises.check_n_step_returns(lambda r, d, v, g: _returns_loop(r, d, np.zeros_like(v), g))


def test_a_policy_loss_that_moves_the_value_is_rejected():
    # same values as the reference, but the advantage is not detached: d policy_loss / d values != 0
    def undetached(logits, values, actions, returns):
        logp = torch.log_softmax(logits, -1)
        adv = returns - values
        return (-(logp.gather(-1, actions[:, None]).squeeze(-1) * adv).sum(), adv.pow(2).sum(),
                -(logp.exp() * logp).sum())

    with pytest.raises(AssertionError, match="d policy_loss / d values"):
        exercises.check_a3c_losses(undetached)


def test_a_value_loss_on_detached_values_is_rejected():
    def detached_value(logits, values, actions, returns):
        pl, _, ent = a3c_losses(logits, values, actions, returns)
        return pl, (returns - values.detach()).pow(2).sum(), ent

    with pytest.raises(AssertionError, match="value_loss carries no gradient"):
        exercises.check_a3c_losses(detached_value)


def test_losses_returned_as_floats_are_rejected():
    with pytest.raises(AssertionError, match="no gradient"):
        exercises.check_a3c_losses(lambda *a: tuple(x.item() for x in a3c_losses(*a)))


def test_an_entropy_of_the_wrong_distribution_is_rejected():
    def entropy_of_logits(logits, values, actions, returns):
        pl, vl, _ = a3c_losses(logits, values, actions, returns)
        return pl, vl, -(torch.softmax(logits, -1) * logits).sum()  # logits in place of log-probabilities

    with pytest.raises(AssertionError, match="entropy"):
        exercises.check_a3c_losses(entropy_of_logits)


def _relabel(nxt, goals, dones, goal_set, gamma, use_dones=True, forget_visits=False, own_goal=False):
    out, start = [], 0
    last = {int(g): -1 for g in goal_set}
    for t, s in enumerate(nxt):
        if s in last and (own_goal or s != goals[t]):
            steps = np.arange(start if forget_visits else max(start, last[s] + 1), t + 1)
            out.append((s, steps, np.eye(len(steps))[-1], gamma ** (t - steps)))
        if s in last:
            last[s] = t
        reset = dones[t] if use_dones else s == goals[t]
        if reset:
            start = t + 1
            last = dict.fromkeys(last, t)
    return out


def test_the_loop_reference_for_relabelling_is_accepted():
    assert "agree" in exercises.check_relabel(_relabel)


def test_the_issue_case_of_a_truncated_episode():
    # next=[5, 3, 9], goals=[1, 1, 7], dones=[F, T, F]: the episode of goal 1 was cut at step 1,
    # so the extra rollout for 9 is step 2 alone
    (extra,) = relabel_for_goals([5, 3, 9], [1, 1, 7], [False, True, False], [1, 7, 9])
    assert extra.goal == 9 and extra.steps.tolist() == [2]
    (_, wrong, _, _), = _relabel([5, 3, 9], [1, 1, 7], [False, True, False], [1, 7, 9], 0.9, use_dones=False)
    assert wrong.tolist() == [0, 1, 2]


def test_a_relabeller_that_ignores_dones_is_rejected():
    # it resets only where the acting goal was reached, so a step-cap truncation goes unnoticed
    with pytest.raises(AssertionError, match=r"dones=\[False, True, False\]"):
        exercises.check_relabel(lambda *a: _relabel(*a, use_dones=False))


def test_a_relabeller_that_reuses_earlier_visits_is_rejected():
    with pytest.raises(AssertionError, match="case 1"):
        exercises.check_relabel(lambda *a: _relabel(*a, forget_visits=True))


def test_a_relabeller_that_counts_the_acting_goal_is_rejected():
    with pytest.raises(AssertionError, match="extra rollouts"):
        exercises.check_relabel(lambda *a: _relabel(*a, own_goal=True))


def test_spl_without_max_of_taken_and_shortest_is_rejected():
    def no_max(s, l, p):
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(np.mean(np.where(s, l / p, 0.0)))

    with pytest.raises(AssertionError, match="taken="):
        exercises.check_spl(no_max)


def test_spl_averaged_over_successes_only_is_rejected():
    def over_successes(s, l, p):
        s = np.asarray(s, bool)
        return float(np.mean(l[s] / np.maximum(np.maximum(p[s], l[s]), 1))) if s.any() else 0.0

    with pytest.raises(AssertionError, match="case 0"):
        exercises.check_spl(over_successes)


def _reach(result, fraction, rule="first"):
    from mgvn.experiments import complete_curve, smooth_curve

    raw = complete_curve(result)
    c = smooth_curve(raw, 5)
    frames = np.asarray(result["curve_frames"])[:len(raw)][len(raw) - len(c):]
    target = fraction * result["final_eval"]["oracle"]["episodes_per_2000_frames"]
    if rule == "stays":  # the first frame after which the curve stays at or above the target
        below = np.flatnonzero(c < target)
        k = 0 if not len(below) else below[-1] + 1
        return int(frames[k]) if k < len(c) else None
    if rule == "first-window":  # dated by the first window of the average, not the last
        frames = np.asarray(result["curve_frames"])[:len(c)]
    hit = np.flatnonzero(c > target if rule == "strict" else c >= target)
    return int(frames[hit[0]]) if len(hit) else None


def test_the_loop_reference_for_frames_to_reach_is_accepted():
    assert "agree" in exercises.check_frames_to_reach(_reach)


def test_frames_to_reach_that_waits_for_the_curve_to_stay_up_is_rejected():
    with pytest.raises(AssertionError, match="case 5"):
        exercises.check_frames_to_reach(lambda r, f: _reach(r, f, "stays"))


def test_frames_to_reach_dated_by_the_first_window_is_rejected():
    with pytest.raises(AssertionError, match="case 0"):
        exercises.check_frames_to_reach(lambda r, f: _reach(r, f, "first-window"))


def test_frames_to_reach_with_a_strict_comparison_is_rejected():
    with pytest.raises(AssertionError, match="got None"):
        exercises.check_frames_to_reach(lambda r, f: _reach(r, f, "strict"))


# ------------------------------------------------------------------ Fig. 7's baselines (chapter 6)

def test_the_icm_bonus_checker_accepts_eq_6_and_rejects_near_misses():
    assert "agree" in exercises.check_intrinsic_reward(lambda p, a, eta: eta / 2 * ((p - a) ** 2).sum(-1))
    wrong = {
        "averaged over the features": lambda p, a, eta: eta / 2 * ((p - a) ** 2).mean(-1),
        "not halved": lambda p, a, eta: eta * ((p - a) ** 2).sum(-1),
        "the norm, not its square": lambda p, a, eta: eta / 2 * (p - a).norm(dim=-1),
        "one number for the batch": lambda p, a, eta: eta / 2 * ((p - a) ** 2).sum(-1).mean(),
    }
    for name, fn in wrong.items():
        with pytest.raises(AssertionError):
            exercises.check_intrinsic_reward(fn)


def test_the_her_checker_agrees_with_her_relabel_and_rejects_near_misses():
    from mgvn.baselines.her import her_relabel

    rng = np.random.default_rng(0)
    for nxt, cand in [([4, 5, 6, 5], [5]), ([1, 2, 3, 4, 5, 6], None), ([2, 2, 7], [2, 7, 9]), ([3, 8], [9])]:
        rl = her_relabel(nxt, 60, rng, "future", cand)  # many draws: every possible relabelling appears
        drawn = {(int(t), int(g), float(r)) for t, g, r in zip(rl.steps, rl.goals, rl.rewards)}
        assert drawn == set(exercises.future_relabels(nxt, cand))
    assert "agree" in exercises.check_her_future(exercises.future_relabels)

    def strictly_later(nxt, cand):  # j > t: never the rewarded transition
        ok = (lambda s: True) if cand is None else (lambda s: s in cand)
        return [(t, g, float(nxt[t] == g)) for t in range(len(nxt)) for g in set(nxt[t + 1:]) if ok(g)]

    def whole_episode(nxt, cand):  # states before t too
        ok = (lambda s: True) if cand is None else (lambda s: s in cand)
        return [(t, g, float(nxt[t] == g)) for t in range(len(nxt)) for g in set(nxt) if ok(g)]

    def any_state(nxt, cand):  # ignores which states may serve as goals
        return exercises.future_relabels(nxt, None)

    def never_rewarded(nxt, cand):
        return [(t, g, 0.0) for t, g, _ in exercises.future_relabels(nxt, cand)]

    for fn in (strictly_later, whole_episode, any_state, never_rewarded):
        with pytest.raises(AssertionError):
            exercises.check_her_future(fn)


def test_the_td_target_checker_takes_the_hand_computed_values_and_rejects_near_misses():
    right = lambda r, d, q, g: r + g * q.max(1).values * (~d).float()  # noqa: E731
    assert "agree" in exercises.check_td_targets(right)
    r, d, q = torch.tensor([0.0, 1.0, 0.0]), torch.tensor([False, True, False]), \
        torch.tensor([[0.1, 0.5, 0.2], [0.9, 0.9, 0.9], [-0.2, -0.1, -0.3]])
    assert torch.allclose(right(r, d, q, 0.9), torch.tensor([0.45, 1.0, -0.09]))  # the docstring's case by hand
    wrong = {
        "bootstraps past the goal": lambda r, d, q, g: r + g * q.max(1).values,
        "the mean over actions": lambda r, d, q, g: r + g * q.mean(1) * (~d).float(),
        "the first action's value": lambda r, d, q, g: r + g * q[:, 0] * (~d).float(),
        "no discount": lambda r, d, q, g: r + q.max(1).values * (~d).float(),
        "one number for the batch": lambda r, d, q, g: (r + g * q.max(1).values * (~d).float()).mean(),
    }
    for name, fn in wrong.items():
        with pytest.raises(AssertionError):
            exercises.check_td_targets(fn)
