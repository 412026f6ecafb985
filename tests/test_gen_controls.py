"""The controls of Fig. 8's test (mgvn.generalisation.controls) on tiny constructed rooms and policies."""

import json

import numpy as np
import pytest
import torch

from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_episodes
from mgvn.generalisation import controls
from mgvn.generalisation.net import build_variant
from mgvn.generalisation.train import FeaturePolicy
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room


@pytest.fixture(scope="module")
def rooms():
    return [build_graph(small_room(4, 3, s)) for s in (0, 1)]


class ForwardBiased:
    """Ignores the target: forward with probability 0.6, each turn 0.2."""

    def reset(self, mask):
        pass

    def act(self, states, goals, rng):
        return controls.FrequencyWalk([0.6, 0.2, 0.2]).act(states, goals, rng)


class TargetGreedy(ShortestPathPolicy):
    """The oracle: uses the target it is shown, and nothing else."""


def test_the_derangement_never_gives_an_episode_its_own_target_and_uses_every_other():
    targets = np.array([3, 8, 11, 20, 5])
    shown = controls.shuffled_targets(targets, 40, seed=0)
    own = np.repeat(targets, 40)
    assert shown.shape == own.shape and not (shown == own).any()
    for t in targets:
        assert set(shown[own == t]) == set(targets) - {t}
    with pytest.raises(ValueError, match="two distinct"):
        controls.shuffled_targets(np.array([4]), 3, 0)


def test_the_frequency_walk_reproduces_its_frequencies():
    walk = controls.FrequencyWalk([5, 3, 2])
    a = walk.act(np.zeros(200_000, dtype=np.int64), np.zeros(200_000, dtype=np.int64), np.random.default_rng(0))
    np.testing.assert_allclose(np.bincount(a, minlength=3) / len(a), [0.5, 0.3, 0.2], atol=0.005)
    with pytest.raises(ValueError):
        controls.FrequencyWalk([1, -1, 1])


def test_the_test_episodes_are_evaluate_episodes_and_the_actions_are_counted_while_episodes_run(rooms):
    room, goals = rooms[0], rooms[0].choose_goals(3, 0)
    for pol in (RandomPolicy(), ShortestPathPolicy(room)):
        ref = evaluate_episodes(room, pol, goals, 10, 30, seed=7)
        got, rec = controls.run_test_episodes(room, pol, goals, 10, 30, seed=7)
        np.testing.assert_array_equal(got.success, ref.success)
        np.testing.assert_array_equal(got.length, ref.length)
        assert rec["action_counts"].sum() == got.length.sum()  # one action per step of a running episode


def test_a_policy_that_ignores_the_target_scores_the_same_with_shuffled_targets(rooms):
    room, goals = rooms[0], rooms[0].choose_goals(4, 0)
    r = controls.evaluate_room_controls(room, lambda sc: ForwardBiased(), goals, 50, 40, seed=3)
    assert r["shuffled_targets"] == r["policy"]  # same draws, target unused: identical episodes
    np.testing.assert_allclose(r["action_frequencies"], [0.6, 0.2, 0.2], atol=0.03)
    # the frequency walk has the policy's action bias, so it scores like it up to sampling noise (200 episodes)
    assert abs(r["action_frequency_walk"] - r["policy"]) < 0.12


def test_a_policy_that_uses_the_target_loses_it_when_the_targets_are_shuffled(rooms):
    room, goals = rooms[0], rooms[0].choose_goals(4, 0)
    r = controls.evaluate_room_controls(room, lambda sc: TargetGreedy(sc), goals, 20, 40, seed=3)
    assert r["policy"] == 1.0 == r["oracle"]
    assert r["shuffled_targets"] < 0.5


def test_evaluate_controls_on_a_network_is_json_and_its_policy_rate_is_the_held_out_tests(rooms, monkeypatch):
    # a tiny feature table stands in for the backbone's: 8-D features of each state of each room
    tables = {r.name: np.random.default_rng(k).normal(size=(r.num_states, 8)).astype(np.float32)
              for k, r in enumerate(rooms)}
    from mgvn.generalisation import train as gtrain

    monkeypatch.setattr(gtrain, "scene_features", lambda scene, backbone=None: tables[scene.name])
    torch.manual_seed(0)
    net = build_variant("a3c+loop", feature_dim=8)
    goals = {r.name: r.choose_goals(3, 0) for r in rooms}
    out = controls.evaluate_controls(net, rooms[:1], rooms[1:], episodes_per_goal=10, max_steps=30, seed=5,
                                     goals=goals)
    json.dumps(out)
    assert set(out) == {"protocol", "training", "held_out"}
    for part, room in (("training", rooms[0]), ("held_out", rooms[1])):
        s = out[part]
        ref = evaluate_episodes(room, FeaturePolicy(net, room, greedy=False), goals[room.name], 10, 30, 5)
        assert s["per_room"][room.name]["policy"] == ref.success_rate
        assert s["excess"] == pytest.approx(s["policy"] - max(s[k] for k in controls.CONTROLS))
        assert 0.9 < s["policy_entropy_of_ln3"] <= 1.0  # an untrained policy is near uniform
        assert s["episodes"] == 30


def test_the_controls_table_has_a_row_per_room_set_with_the_excess_in_points():
    from mgvn.generalisation.controls import controls_table

    part = lambda pol, best: {"policy": pol, "random": 0.13, "shuffled_targets": best, "action_frequency_walk": 0.1,
                              "oracle": 1.0, "policy_entropy_of_ln3": 0.9, "excess": pol - best,
                              "per_room": {"a": {}, "b": {}}}
    text = controls_table({"protocol": {"episodes_per_goal": 20, "max_steps": 150, "policy": "sampling"},
                           "training": part(0.5, 0.2), "held_out": part(0.18, 0.15)})
    lines = text.splitlines()
    assert lines[0].count("|") == lines[1].count("|") == lines[2].count("|") == 9  # 8 columns in every row
    assert lines[2].startswith("| training (2) | 50.0% | 13.0% | 20.0% | 10.0% | 100% | 0.900 | +30.0 |")
    assert lines[3].startswith("| held out (2) | 18.0% | 13.0% | 15.0% |") and lines[3].endswith("| +3.0 |")
    assert "at most 150 actions, the policy sampling" in text
