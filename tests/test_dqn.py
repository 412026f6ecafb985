"""DQN and DQN+HER (mgvn.baselines): TD targets, the epsilon schedule, the buffer, HER relabelling,
resume, the runner, the goal-env view with Stable-Baselines3, and learning on the tiny room."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from mgvn.baselines.dqn import (DQNConfig, GoalQNetwork, QPolicy, ReplayBuffer, dqn_loss, linear_schedule,
                                td_targets, train)
from mgvn.baselines.her import GoalNavigationEnv, her_relabel
from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_frames
from mgvn.nets import Encoder
from mgvn.runs import load_checkpoint, observation_tensor
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room


@pytest.fixture(scope="module")
def room():
    return build_graph(small_room(4, 3, 0))


# ------------------------------------------------------------------ the pieces

def test_td_targets_match_hand_computed_values():
    rewards = torch.tensor([0.0, 1.0, 0.0, 0.0])
    terminated = torch.tensor([False, True, False, True])
    next_q = torch.tensor([[0.5, 2.0, -1.0], [9.0, 9.0, 9.0], [-3.0, -2.0, -4.0], [7.0, 0.0, 0.0]])
    # y = r + 0.9 * max_a Q(s', a) * (1 - terminated)
    expected = torch.tensor([0.0 + 0.9 * 2.0, 1.0, 0.0 + 0.9 * -2.0, 0.0])
    assert torch.allclose(td_targets(rewards, terminated, next_q, 0.9), expected)


def test_dqn_loss_is_the_mean_squared_td_error_of_the_taken_actions(bathroom):
    torch.manual_seed(0)
    q, target = GoalQNetwork(), GoalQNetwork()
    inputs = Encoder.preprocess(observation_tensor(bathroom))
    batch = {"states": torch.tensor([0, 5, 5]), "goals": torch.tensor([9, 9, 3]), "actions": torch.tensor([2, 0, 1]),
             "rewards": torch.tensor([0.0, 1.0, 0.0]), "next_states": torch.tensor([1, 9, 6]),
             "terminated": torch.tensor([False, True, False])}
    loss, old_val = dqn_loss(q, target, inputs, batch, 0.99)
    with torch.no_grad():  # the same without detail 2 (each view encoded once): one image at a time
        def naive(net, s, g):
            return net.head(net.encoder(inputs[[s]]), net.encoder(inputs[[g]]))[0]
        y = [float(batch["rewards"][i]) + 0.99 * (not batch["terminated"][i]) *
             float(naive(target, int(batch["next_states"][i]), int(batch["goals"][i])).max()) for i in range(3)]
        v = [float(naive(q, int(batch["states"][i]), int(batch["goals"][i]))[batch["actions"][i]]) for i in range(3)]
    assert np.allclose(old_val.detach().numpy(), v, atol=1e-5)
    assert float(loss.detach()) == pytest.approx(np.mean((np.array(y) - np.array(v)) ** 2), rel=1e-4)


def test_epsilon_falls_linearly_then_stays_at_its_end_value():
    duration = 0.1 * 10_000
    assert linear_schedule(1.0, 0.01, duration, 0) == 1.0
    assert linear_schedule(1.0, 0.01, duration, 500) == pytest.approx(1.0 - 0.99 * 0.5)
    assert linear_schedule(1.0, 0.01, duration, 1000) == pytest.approx(0.01)
    assert linear_schedule(1.0, 0.01, duration, 9000) == 0.01


def test_the_replay_buffer_is_a_ring_of_indices():
    rb = ReplayBuffer(5)
    for start in (0, 3):
        n = np.arange(start, start + 3)
        rb.add(n, n + 100, n % 3, np.zeros(3), n + 1, n == 4)
    assert rb.size == 5 and rb.pos == 1
    assert rb.data["states"].tolist() == [5, 1, 2, 3, 4]  # 0 overwritten by 5
    assert rb.data["terminated"].tolist() == [False, False, False, False, True]
    assert ReplayBuffer(100_000).nbytes < 3_000_000  # 100k transitions in a few MB
    batch = rb.sample(64, np.random.default_rng(0))
    assert batch["states"].dtype == torch.int64 and set(batch["states"].tolist()) <= {1, 2, 3, 4, 5}


# ------------------------------------------------------------------ HER

def test_her_future_relabels_with_states_reached_at_or_after_each_step():
    next_states = np.array([10, 11, 12, 13, 14])
    rl = her_relabel(next_states, 4, np.random.default_rng(0))  # any state may be a goal
    assert rl.steps.tolist() == [t for t in range(5) for _ in range(4)]
    for t, g, r, d in zip(rl.steps, rl.goals, rl.rewards, rl.terminated):
        assert g in next_states[t:]  # "future": reached at step t or later
        assert r == float(g == next_states[t]) and d == (g == next_states[t])  # terminal where the goal is reached
    assert (rl.goals[rl.steps == 4] == 14).all() and rl.rewards[rl.steps == 4].tolist() == [1.0] * 4


def test_her_relabels_only_with_goal_candidates_when_asked():
    next_states = np.array([1, 2, 3, 2, 5, 6])
    rl = her_relabel(next_states, 4, np.random.default_rng(1), goal_candidates=[2, 6])
    assert set(rl.goals.tolist()) <= {2, 6}
    assert rl.steps.tolist() == [t for t in range(6) for _ in range(4)]  # every step has a candidate ahead (6)
    assert (rl.goals[rl.steps >= 4] == 6).all()  # after the last visit of 2, only 6 lies ahead
    # no candidate ahead: those steps are not relabelled
    rl = her_relabel(np.array([2, 1, 1]), 2, np.random.default_rng(0), goal_candidates=[2])
    assert rl.steps.tolist() == [0, 0] and rl.goals.tolist() == [2, 2] and rl.terminated.all()
    final = her_relabel(next_states, 4, None, "final", goal_candidates=[2, 3])
    assert final.steps.tolist() == [0, 1, 2, 3] and final.goals.tolist() == [2, 2, 2, 2]
    assert final.rewards.tolist() == [0, 1, 0, 1]


def test_her_relabels_a_truncated_episode_like_any_other():
    """An episode cut by the step cap never reached its goal: every reward it stored was 0, yet HER's
    transitions reach their goals, and the last step can only be relabelled with its own next state."""
    rng = np.random.default_rng(3)
    next_states = rng.integers(0, 20, size=50)
    rl = her_relabel(next_states, 4, rng)
    assert len(rl.steps) == 200 and rl.rewards.sum() >= 4
    assert (rl.goals[rl.steps == 49] == next_states[49]).all() and rl.terminated[rl.steps == 49].all()
    assert rl.terminated.tolist() == (rl.rewards == 1).tolist()


def test_the_goal_env_view_trains_with_sb3_dqn_and_her(room):
    sb3 = pytest.importorskip("stable_baselines3")
    from gymnasium.wrappers import TimeLimit
    from stable_baselines3.her import HerReplayBuffer

    env = TimeLimit(GoalNavigationEnv(scene=room, num_goals=2), max_episode_steps=20)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    a, d = np.stack([obs["achieved_goal"]] * 2), np.stack([obs["achieved_goal"], obs["desired_goal"]])
    assert env.unwrapped.compute_reward(a, d, [{}, {}]).tolist() == [1.0, 0.0]  # vectorised over a batch
    model = sb3.DQN("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                    replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                    buffer_size=1000, learning_starts=100, batch_size=16, train_freq=4, seed=0, device="cpu")
    model.learn(300)
    assert model.num_timesteps >= 300 and model.replay_buffer.size() > 0


# ------------------------------------------------------------------ training

SMALL = DQNConfig(scene="Small", num_goals=2, total_frames=400, learning_starts=200, buffer_size=2000,
                  target_network_frequency=100, checkpoint_every=300, threads_per_worker=1)


def test_a_resumed_run_equals_an_uninterrupted_one(room, tmp_path):
    for method in ("dqn", "dqn+her"):
        cfg = dataclasses.replace(SMALL, method=method)
        whole = train(cfg, scene=room, progress=False)
        ckpt = tmp_path / f"{method}.pt"

        def kill(frames, stats, net):  # the run dies one step after its checkpoint at 300 frames
            if frames > 300:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            train(cfg, checkpoint=ckpt, scene=room, progress=False, callback=kill)
        assert load_checkpoint(ckpt)["frames"] == 300
        resumed = train(cfg, checkpoint=ckpt, scene=room, progress=False)
        assert resumed.frames == whole.frames == 400 and resumed.curve.tolist() == whole.curve.tolist()
        assert resumed.stats["updates"] == whole.stats["updates"] == (400 - 200) // 4
        for a, b in zip(whole.net.parameters(), resumed.net.parameters()):
            assert torch.equal(a, b)
        if method == "dqn+her":
            assert whole.stats["relabelled"] > 0
        with pytest.raises(ValueError, match="different configuration"):
            train(dataclasses.replace(cfg, lr=1e-3), checkpoint=ckpt, scene=room, progress=False)


def test_fused_adam_trains_what_the_default_adam_trains_to_float_rounding(room, monkeypatch):
    import mgvn.baselines.dqn as dqn

    runs = {}
    for fused in (True, False):
        monkeypatch.setattr(dqn, "ADAM_FUSED", fused)
        runs[fused] = train(SMALL, scene=room, progress=False)
    fused, default = runs[True], runs[False]
    assert fused.stats["updates"] == default.stats["updates"] == (400 - 200) // 4
    assert fused.curve.tolist() == default.curve.tolist()
    for a, b in zip(fused.net.parameters(), default.net.parameters()):
        assert torch.allclose(a, b, rtol=0, atol=1e-6)


def test_the_runner_trains_and_evaluates_a_dqn_run(tmp_path):
    from mgvn.runner import run_grid

    cfg = DQNConfig(scene="Bathroom", num_goals=2, method="dqn+her", total_frames=400, learning_starts=200,
                    buffer_size=1000, threads_per_worker=1)
    [path] = run_grid([cfg], tmp_path, eval_frames=200, eval_episodes_per_goal=1, progress=False)
    r = json.loads(open(path).read())
    assert r["learner"] == "dqn" and r["name"] == "Bathroom-s0_2goals_dqn+her_seed0" and r["frames"] == 400
    assert len(r["curve"]) == 1 and r["train_wall_time_s"] > 0 and {"greedy", "sampling"} <= set(r["final_eval"])
    final = tmp_path / "checkpoints" / "Bathroom-s0_2goals_dqn+her_seed0.final.pt"
    assert final.exists()
    from mgvn.__main__ import main  # the trained network is evaluated like an A3C checkpoint

    assert main(["evaluate", str(final), "--frames", "200", "--episodes-per-goal", "1"]) == 0
    run_grid([cfg], tmp_path, eval_frames=200, eval_episodes_per_goal=1, progress=False)  # found done: not retrained
    assert json.loads(open(path).read())["provenance"] == r["provenance"]


@pytest.mark.learning
def test_dqn_learns_the_tiny_task(room):
    """Budget: the 48-state room, 2 goals, 12,000 frames of 4 environments, gamma 0.9, lr 3e-4 (~35 s).

    Measured (seed 0): the training curve left the random level (~16 episodes per 2000 frames)
    after ~8k frames (197, then 349 in the last window); the greedy policy scored 390 of the
    oracle's 393. gamma 0.9, not the paper's 0.99: with 0.99 the values of a state's actions
    differ by about 1% (``0.99 ** d`` against ``0.99 ** (d + 1)``), and in 16,000 frames the
    greedy policy still looped (1.5-13 against random's 16; Q about 0.93 everywhere). lr 1e-4
    (CleanRL's) reached the oracle too, at 16,000 frames; 1e-3 did not learn.
    """
    cfg = DQNConfig(scene="Small", num_goals=2, method="dqn", gamma=0.9, num_envs=4, total_frames=12_000,
                    learning_starts=1000, buffer_size=12_000, target_network_frequency=250,
                    exploration_fraction=0.25, lr=3e-4, checkpoint_every=10 ** 9, threads_per_worker=1)
    r = train(cfg, scene=room, progress=False)
    random = evaluate_frames(room, RandomPolicy(), r.goals, 4000)
    oracle = evaluate_frames(room, ShortestPathPolicy(room), r.goals, 4000)
    assert r.curve[:2].mean() < 2 * random, "the run should start at random level"
    learned = evaluate_frames(room, QPolicy(r.net, room, greedy=True), r.goals, 4000)
    assert learned > 0.5 * oracle, f"greedy DQN {learned:.1f} episodes/2000 frames, oracle {oracle:.1f}, random {random:.1f}"


def test_the_fig7_grid_lists_the_dqn_baselines_single_branch_with_one_environment_per_scene():
    from mgvn.experiments import fig7_grid
    from mgvn.runner import run_name

    cfgs = fig7_grid({4: 1000, 2: 500}, seeds=(0,), goal_counts=(2,), scaling=(2,),
                     methods=("invdm+mgcl", "dqn", "dqn+her"), num_workers=1, envs_per_worker=4, checkpoint_every=500)
    names = [run_name(c) for c in cfgs]
    assert len(names) == len(set(names)) == 2 * (2 + 1 + 1)  # per part: A3C's two models, DQN's and DQN+HER's one
    dqn = [c for c in cfgs if isinstance(c, DQNConfig)]
    assert {c.method for c in dqn} == {"dqn", "dqn+her"} and all(c.num_envs == len(c.scenes) for c in dqn)
    assert all(c.checkpoint_every == 500 for c in dqn)  # the overrides DQNConfig has
    assert "Bathroom+Bedroom+Kitchen+LivingRoom-s0_2goals_dqn+her_single-branch_seed0" in names
    with pytest.raises(ValueError, match="unknown method"):
        fig7_grid({4: 1000}, methods=("sarsa",))
