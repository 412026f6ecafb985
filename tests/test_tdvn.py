"""TdVN (Zhu et al. 2017): shapes, the siamese layer shared, per-scene layers, the history of views, the reward."""

import dataclasses

import numpy as np
import pytest
import torch

from mgvn.baselines.tdvn import SHAPED_REWARD, TdVNConfig, TdVNNet, history_rows, tdvn_reward

SMALL = TdVNConfig(feature_dim=8, embed_dim=16, fusion_dim=12, scene_dim=10)


def test_shapes_with_a_goal_view_or_its_stack_and_leading_dims():
    torch.manual_seed(0)
    net = TdVNNet(SMALL, num_scenes=3)
    state, goal = torch.randn(5, 4, 8), torch.randn(5, 8)
    logits, value = net(state, goal, torch.tensor([0, 1, 2, 1, 0]))
    assert logits.shape == (5, 3) and value.shape == (5,)
    stacked = goal.unsqueeze(1).expand(5, 4, 8)
    torch.testing.assert_close(net(state, stacked, 1), net(state, goal, 1))  # the goal is tiled four times
    logits, value = net(torch.randn(2, 5, 4, 8), torch.randn(2, 5, 8), torch.zeros(2, 5, dtype=torch.long))
    assert logits.shape == (2, 5, 3) and value.shape == (2, 5)


def test_default_sizes_follow_the_code():
    net = TdVNNet(TdVNConfig(), num_scenes=4)
    assert (net.siamese.in_features, net.siamese.out_features) == (4 * 1280, 512)
    assert (net.fusion.in_features, net.fusion.out_features) == (1024, 512)
    assert net.scene_fc.weight.shape == (4, 512, 512)
    assert net.policy.weight.shape == (4, 512, 3) and net.value.weight.shape == (4, 512, 1)
    bound = 1 / (4 * 1280) ** 0.5  # the code's uniform +-1/sqrt(fan in)
    with torch.no_grad():
        assert float(net.siamese.weight.abs().max()) <= bound and float(net.siamese.bias.abs().max()) <= bound


def test_state_and_goal_share_the_siamese_layer():
    torch.manual_seed(0)
    net = TdVNNet(SMALL)
    outputs = []  # the siamese layer's outputs in each forward: the state's, then the goal's
    net.siamese.register_forward_hook(lambda module, args, out: outputs.append(out.detach().clone()))
    state, goal = torch.randn(3, 4, 8), torch.randn(3, 8)
    net(state, goal)
    state_before, goal_before = outputs
    with torch.no_grad():
        net.siamese.weight[0, 0] += 1.0  # one weight
    outputs.clear()
    net(state, goal)
    state_after, goal_after = outputs
    assert not torch.allclose(state_before[:, 0], state_after[:, 0])  # moves the state's embedding
    assert not torch.allclose(goal_before[:, 0], goal_after[:, 0])  # and the goal's
    torch.testing.assert_close(state_before[:, 1:], state_after[:, 1:])
    net.zero_grad()
    logits, _ = net(torch.zeros(3, 4, 8), goal)  # the state's embedding is constant: only the goal's path learns
    logits.sum().backward()
    assert net.siamese.weight.grad.abs().sum() > 0


def test_scene_layers_differ_and_only_the_selected_scene_learns():
    torch.manual_seed(0)
    net = TdVNNet(SMALL, num_scenes=3)
    assert not torch.allclose(net.scene_fc.weight[0], net.scene_fc.weight[1])
    state, goal = torch.randn(4, 4, 8), torch.randn(4, 8)
    out0, out2 = net(state, goal, 0), net(state, goal, 2)
    assert not torch.allclose(out0[0], out2[0])
    net.zero_grad()
    logits, value = net(state, goal, torch.tensor([2, 2, 0, 2]))
    (logits.sum() + value.sum()).backward()
    for layer in (net.scene_fc, net.policy, net.value):
        norms = layer.weight.grad.flatten(1).abs().sum(1)
        assert norms[0] > 0 and norms[2] > 0 and norms[1] == 0
    assert net.fusion.weight.grad.abs().sum() > 0  # the shared layers learn from every scene


def test_history_rows_on_an_episode_with_a_reset():
    # env 0: an episode 10 -> 11 -> 11 (blocked) -> 12, then a new one from 30 -> 31
    # env 1: carried over from the previous rollout, never reset
    states = torch.tensor([[10, 5], [11, 6], [11, 7], [12, 8], [30, 9], [31, 4]])
    starts = torch.zeros(6, 2, dtype=torch.bool)
    starts[0, 0] = starts[4, 0] = True
    prev = torch.tensor([[0, 0, 0, 0], [1, 2, 3, 4]])
    rows = history_rows(states, starts, prev)
    assert rows.shape == (6, 2, 4)
    np.testing.assert_array_equal(rows[:, 0].numpy(), [[10, 10, 10, 10], [10, 10, 10, 11], [10, 10, 11, 11],
                                                       [10, 11, 11, 12], [30, 30, 30, 30], [30, 30, 30, 31]])
    np.testing.assert_array_equal(rows[:, 1].numpy(), [[2, 3, 4, 5], [3, 4, 5, 6], [4, 5, 6, 7],
                                                       [5, 6, 7, 8], [6, 7, 8, 9], [7, 8, 9, 4]])
    # carried across rollouts: the next call continues from the last rows
    nxt = history_rows(torch.tensor([[32, 1]]), torch.tensor([[False, False]]), rows[-1])
    np.testing.assert_array_equal(nxt[0].numpy(), [[30, 30, 31, 32], [8, 9, 4, 1]])
    table = torch.arange(40.0).unsqueeze(-1).expand(40, 3)  # a features table (N, D)
    assert table[rows].shape == (6, 2, 4, 3)


def test_history_rows_without_prev_needs_episode_starts():
    rows = history_rows(torch.tensor([[3], [4]]), torch.tensor([[True], [False]]))
    np.testing.assert_array_equal(rows[:, 0].numpy(), [[3, 3, 3, 3], [3, 3, 3, 4]])
    with pytest.raises(ValueError):
        history_rows(torch.tensor([[3]]), torch.tensor([[False]]))


def test_reward_binary_by_default_and_shaped_as_the_code():
    reached = torch.tensor([True, False, False])
    blocked = torch.tensor([False, True, False])
    np.testing.assert_allclose(tdvn_reward(reached, blocked, TdVNConfig()).numpy(), [1.0, 0.0, 0.0])
    shaped = dataclasses.replace(TdVNConfig(), **SHAPED_REWARD)
    np.testing.assert_allclose(tdvn_reward(reached, blocked, shaped).numpy(), [10.0, -0.1, -0.01], rtol=1e-6)
