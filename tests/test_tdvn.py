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


# ------------------------------------------------------------------ the trainer and its policy

from mgvn.scenes.graph import build_graph  # noqa: E402
from mgvn.scenes.spec import small_room  # noqa: E402


@pytest.fixture(scope="module")
def room():
    return build_graph(small_room(4, 3, 0))


RUN = TdVNConfig(scene="Small", num_goals=2, num_envs=4, total_frames=400, checkpoint_every=200, seed=2,
                 threads_per_worker=1)


def test_a_resumed_run_equals_an_uninterrupted_one(room, tmp_path):
    from mgvn.baselines.tdvn import train
    from mgvn.runs import load_checkpoint

    full = train(RUN, scene=room, progress=False)
    ckpt = tmp_path / "tdvn.pt"
    half = train(dataclasses.replace(RUN, total_frames=200), checkpoint=ckpt, scene=room, progress=False)
    assert half.frames == 200 and load_checkpoint(ckpt)["frames"] == 200
    resumed = train(RUN, checkpoint=ckpt, scene=room, progress=False)
    assert resumed.frames == 400 and resumed.curve.tolist() == full.curve.tolist()
    for a, b in zip(full.net.parameters(), resumed.net.parameters()):
        assert torch.equal(a, b)
    assert full.stats["updates"] == 400 // (RUN.t_max * RUN.num_envs)
    with pytest.raises(ValueError, match="different configuration|differs"):
        train(dataclasses.replace(RUN, lr=1e-3), checkpoint=ckpt, scene=room, progress=False)


def test_the_policy_keeps_a_history_of_four_views_and_restarts_it_where_told(room):
    from mgvn.baselines.tdvn import TdVNPolicy, network

    torch.manual_seed(0)
    policy = TdVNPolicy(network(RUN), room, greedy=True)
    seen = []

    def spy(hist_feats, goal_feats, scene):
        seen.append(hist_feats.clone())
        return torch.zeros(len(hist_feats), 3), torch.zeros(len(hist_feats))

    policy.net.forward = spy
    policy.reset(np.ones(2, dtype=bool))
    expected = [[[5, 5, 5, 5], [7, 7, 7, 7]], [[5, 5, 5, 6], [7, 7, 7, 7]], [[5, 5, 6, 9], [7, 7, 7, 8]]]
    for states, hist in zip(([5, 7], [6, 7], [9, 8]), expected):
        policy.act(np.array(states), np.array([0, 0]), np.random.default_rng(0))
        assert policy.hist.tolist() == hist
        torch.testing.assert_close(seen[-1], policy.feats[torch.tensor(hist)])  # what the network was given
    policy.reset(np.array([False, True]))  # environment 1 starts a new episode
    policy.act(np.array([10, 3]), np.array([0, 0]), np.random.default_rng(0))
    assert policy.hist.tolist() == [[5, 6, 9, 10], [3, 3, 3, 3]]


def test_config_checks(room):
    with pytest.raises(ValueError, match="feature_dim=8 but efficientnet-lite0 gives 1280"):
        dataclasses.replace(RUN, feature_dim=8).validate(check_scene=False)
    with pytest.raises(ValueError, match="method must be 'tdvn'"):
        dataclasses.replace(RUN, method="a3c").validate(check_scene=False)
    with pytest.raises(ValueError, match="cannot cover 4 scenes"):
        TdVNConfig(scenes=("Bathroom", "Bedroom", "Kitchen", "LivingRoom"), num_envs=2).validate()


def test_the_runner_trains_and_evaluates_a_tdvn_run_in_two_scenes(tmp_path):
    import json

    from mgvn.runner import result_path, run_grid

    cfg = TdVNConfig(scenes=("Bathroom", "Bedroom"), num_goals=2, num_envs=4, total_frames=200, checkpoint_every=200,
                     threads_per_worker=1)
    run_grid([cfg], tmp_path, eval_frames=200, eval_episodes_per_goal=1, progress=False)
    path = result_path(tmp_path, cfg)
    assert path.name == "Bathroom+Bedroom-s0_2goals_tdvn_multibranch_seed0.json"
    r = json.loads(path.read_text())
    assert r["learner"] == "tdvn" and r["frames"] == 200 and set(r["final_eval_per_scene"]) == {"Bathroom-0", "Bedroom-0"}
    assert r["train_stats"]["updates"] == 200 // (5 * 4)
    assert r["config"]["scenes"] == ["Bathroom", "Bedroom"] and r["curve_frames"] == [2000]


def test_the_fig7_grid_lists_tdvn_once_per_cell():
    from mgvn.experiments import fig7_grid

    cfgs = fig7_grid(frames={4: 1000, 1: 300}, seeds=(0, 1), scaling=(1,), methods=("tdvn",), num_envs=8)
    assert all(isinstance(c, TdVNConfig) and c.num_envs == 8 for c in cfgs)
    assert [(len(c.scenes), c.num_goals, c.seed) for c in cfgs] == [(4, 2, 0), (4, 4, 0), (1, 4, 0),
                                                                     (4, 2, 1), (4, 4, 1), (1, 4, 1)]
    assert [c.total_frames for c in cfgs[:3]] == [1000, 1000, 300]


def test_heads_on_a_goal_embedded_once_equal_the_forward_pass():
    torch.manual_seed(1)
    net = TdVNNet(SMALL, num_scenes=2)
    state, goals = torch.randn(6, 4, 8), torch.randn(3, 8)
    slots, scene = torch.tensor([0, 2, 1, 1, 0, 2]), torch.tensor([0, 1, 1, 0, 0, 1])
    a = net(state, goals[slots], scene)
    b = net.heads(state, net.embed_goal(goals)[slots], scene)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y)


@pytest.mark.learning
def test_tdvn_learns_the_tiny_task():
    """On the 48-state tiny room with 2 goals, 60,000 frames take TdVN from the random level to
    more than half the shortest path's score (the pilot's seed 0 reached 307 of ~395 greedily;
    with Zhu et al.'s optimizer it stayed near the random level: results/pilot-tdvn-optimizer/)."""
    from mgvn.baselines.tdvn import TdVNPolicy, train
    from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_frames
    from mgvn.scenes.graph import build_graph
    from mgvn.scenes.spec import small_room

    room = build_graph(small_room(4, 3, 0))
    cfg = TdVNConfig(scene="Small", num_goals=2, total_frames=60_000, checkpoint_every=10 ** 9,
                     threads_per_worker=1, seed=0)
    r = train(cfg, scene=room, progress=False)
    random = evaluate_frames(room, RandomPolicy(), r.goals, 20_000)
    oracle = evaluate_frames(room, ShortestPathPolicy(room), r.goals, 20_000)
    learned = max(evaluate_frames(room, TdVNPolicy(r.net, room, greedy), r.goals, 20_000) for greedy in (True, False))
    assert r.curve[:5].mean() < 2 * random, "the run should start at the random level"
    assert learned > 0.5 * oracle, f"TdVN scored {learned:.1f}, needs more than half the oracle's {oracle:.1f}"
