"""The gymnasium environment and the batched one."""

from __future__ import annotations

import tracemalloc

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mgvn.envs import ENV_IDS, MAX_EPISODE_STEPS, BatchedNavigation, NavigationEnv
from mgvn.scenes import CATEGORIES
from mgvn.scenes.graph import ROTATE_LEFT, SceneGraph


@pytest.mark.parametrize("env_id", list(ENV_IDS.values()))
def test_check_env(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "goal"}
    assert obs["observation"].shape == (84, 84, 3) and obs["observation"].dtype == np.uint8
    assert env.action_space == gym.spaces.Discrete(3)


def rollout(env, seed, steps=300):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs["observation"].tobytes(), obs["goal"].tobytes(), info["state"], info["goal"])]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(int(rng.integers(3)))
        out.append((obs["observation"].tobytes(), r, term, trunc, info["state"], info["goal"]))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs["observation"].tobytes(), info["state"], info["goal"]))
    return out


def test_seeded_rollouts_identical():
    a = rollout(gym.make("mgvn/Bathroom-v0", max_episode_steps=40), seed=5)
    b = rollout(gym.make("mgvn/Bathroom-v0", max_episode_steps=40), seed=5)
    assert a == b
    c = rollout(gym.make("mgvn/Bathroom-v0", max_episode_steps=40), seed=6)
    assert a != c


def test_reward_and_termination_exactly_at_goal(bathroom):
    env = NavigationEnv(scene=bathroom, num_goals=4)
    for k in range(4):
        obs, info = env.reset(seed=k, options={"goal_index": k})
        assert info["goal"] == env.goals[k] and info["state"] != info["goal"]
        np.testing.assert_array_equal(obs["goal"], bathroom.observations[info["goal"]])
        path = bathroom.shortest_path(info["state"], info["goal"])
        assert len(path) == info["distance"] > 0
        for t, a in enumerate(path):
            obs, r, term, trunc, info = env.step(a)
            last = t == len(path) - 1
            assert r == (1.0 if last else 0.0) and term == last and not trunc
            assert info["distance"] == len(path) - t - 1
        np.testing.assert_array_equal(obs["observation"], obs["goal"])


def test_truncation_at_the_step_cap(bathroom):
    env = gym.make("mgvn/Bathroom-v0", max_episode_steps=12)
    goal = int(env.unwrapped.goals[0])
    far = int(np.argmax(bathroom.distances[:, goal]))
    env.reset(seed=0, options={"goal": goal, "start": far})
    for t in range(1, 13):
        _, r, term, trunc, info = env.step(ROTATE_LEFT)  # turning on the spot never arrives
        assert r == 0.0 and not term and trunc == (t == 12)
    assert bathroom.cells[info["state"]].tolist() == bathroom.cells[far].tolist()


def test_info_fields(bathroom):
    env = NavigationEnv(scene=bathroom)
    _, info = env.reset(seed=1)
    for _ in range(30):
        s, g = info["state"], info["goal"]
        assert info["pose"] == tuple(bathroom.poses[s]) and len(info["pose"]) == 3
        assert info["distance"] == bathroom.distances[s, g]
        _, _, term, _, info = env.step(env.action_space.sample())
        assert info["distance"] >= bathroom.distances[s, g] - 1  # one action gains at most one step
        if term:
            _, info = env.reset()


def test_reset_options(bathroom):
    env = NavigationEnv(scene=bathroom, num_goals=3, goal_seed=2)
    other = int(np.setdiff1d(bathroom.goal_candidates, env.goals)[0])
    _, info = env.reset(seed=0, options={"goal": other})
    assert info["goal"] == other  # any candidate, not only the env's goal set
    for i in range(3):
        assert env.reset(options={"goal_index": i})[1]["goal"] == env.goals[i]
    _, info = env.reset(options={"start": 17, "goal_index": 0})
    assert info["state"] == 17
    seen = {env.reset(seed=s)[1]["goal"] for s in range(40)}
    assert seen == set(env.goals.tolist())  # the default draws from the goal set
    starts = [env.reset(seed=s, options={"goal_index": 0})[1]["state"] for s in range(40)]
    assert len(set(starts)) > 20 and env.goals[0] not in starts
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"goal": other, "goal_index": 0})
    with pytest.raises(ValueError, match="unknown reset option.*'goal', 'goal_index', 'start'"):
        env.reset(options={"target": 3})


def test_explicit_goals_and_render(bathroom):
    goals = [int(g) for g in bathroom.goal_candidates[:2]]
    env = NavigationEnv(scene=bathroom, goals=goals, render_mode="rgb_array")
    np.testing.assert_array_equal(env.goals, goals)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (84, 84 + 4 + 84, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame[:, :84], bathroom.observations[env.state])


# ---------------------------------------------------------------------------- bad arguments

def test_unknown_category():
    with pytest.raises(ValueError) as err:
        gym.make("mgvn/Bathroom-v0", category="Garage")
    assert "'Garage'" in str(err.value) and all(c in str(err.value) for c in CATEGORIES)


def test_goal_not_a_candidate(bathroom):
    bad = int(np.setdiff1d(np.arange(bathroom.num_states), bathroom.goal_candidates)[0])
    for make in (lambda: NavigationEnv(scene=bathroom, goals=[bad]),
                 lambda: NavigationEnv(scene=bathroom).reset(options={"goal": bad}),
                 lambda: BatchedNavigation(bathroom, [bad], 4)):
        with pytest.raises(ValueError) as err:
            make()
        msg = str(err.value)
        assert f"[{bad}]" in msg and "not goal candidates" in msg and "scene.goal_candidates" in msg
    with pytest.raises(ValueError, match="not goal candidates"):
        NavigationEnv(scene=bathroom, goals=[10 ** 6])
    with pytest.raises(ValueError, match="at least one goal"):
        NavigationEnv(scene=bathroom, goals=[])


def test_goal_index_out_of_range(bathroom):
    env = NavigationEnv(scene=bathroom, num_goals=4)
    for i in (4, -1):
        with pytest.raises(IndexError, match=rf"goal_index {i} out of range: this env has 4 goals \(0\.\.3\)"):
            env.reset(options={"goal_index": i})
    with pytest.raises(IndexError, match=r"start .* out of range \[0, 180\)"):
        env.reset(options={"start": bathroom.num_states})


@pytest.mark.parametrize("kwargs, name", [({"scene_seed": 1.5}, "scene_seed"), ({"scene_seed": "0"}, "scene_seed"),
                                          ({"goal_seed": 0.5}, "goal_seed"), ({"num_goals": 2.0}, "num_goals"),
                                          ({"goals": [1.5]}, "goal")])
def test_non_integer_arguments(kwargs, name):
    with pytest.raises(TypeError, match=f"{name} must be an integer, got"):
        gym.make("mgvn/Bathroom-v0", **kwargs)


def test_bad_action_and_batch_arguments(bathroom):
    env = NavigationEnv(scene=bathroom)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be 0 \(MoveForward\), 1 \(RotateLeft\) or 2"):
        env.step(3)
    goals = bathroom.choose_goals(2)
    with pytest.raises(ValueError, match="num_envs must be at least 1"):
        BatchedNavigation(bathroom, goals, 0)
    with pytest.raises(TypeError, match="seed must be an integer"):
        BatchedNavigation(bathroom, goals, 4, seed=0.5)


# ------------------------------------------------------------------------------ batched

def test_batched_matches_single_env(bathroom):
    goals = bathroom.choose_goals(4, seed=1)
    B = 8
    batched = BatchedNavigation(bathroom, goals, B, seed=3)
    singles = [NavigationEnv(scene=bathroom, goals=goals) for _ in range(B)]
    for b, env in enumerate(singles):
        env.reset(options={"start": int(batched.state[b]), "goal": int(batched.goal[b])})
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(400):
        actions = rng.integers(0, 3, B)
        prev = batched.state.copy()
        r = batched.step(actions)
        for b, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(int(actions[b]))
            assert rew == r.reward[b] and term == r.terminated[b] and not r.truncated[b]
            assert info["goal"] == r.prev_goal[b]
            if term:  # the batch reset this one: follow it
                ends += 1
                assert r.goal[b] == goals[(list(goals).index(r.prev_goal[b]) + 1) % len(goals)]
                env.reset(options={"start": int(r.state[b]), "goal": int(r.goal[b])})
            else:
                assert info["state"] == r.state[b] == bathroom.transitions[prev[b], actions[b]]
                np.testing.assert_array_equal(obs["observation"], batched.observation()[b])
        np.testing.assert_array_equal(batched.goal_observation(), bathroom.observations[batched.goal])
    assert ends > 0


def test_batched_truncation_and_start_never_on_goal(bathroom):
    goals = bathroom.choose_goals(2)
    env = BatchedNavigation(bathroom, goals, 64, seed=0, max_episode_steps=5)
    age = np.zeros(64, dtype=int)
    truncations = 0
    for _ in range(20):
        r = env.step(np.random.default_rng(0).integers(0, 3, 64))
        age += 1
        # truncated exactly when an episode that did not reach its goal is 5 steps old
        np.testing.assert_array_equal(r.truncated, (age == 5) & ~r.terminated)
        age[r.terminated | r.truncated] = 0
        truncations += r.truncated.sum()
        assert (env.state != env.goal).all()
    assert truncations > 64


def test_batched_shares_the_scene_observations(bathroom):
    goals = bathroom.choose_goals(4)
    tracemalloc.start()
    try:
        envs = [BatchedNavigation(bathroom, goals, 1024, seed=k) for k in range(4)]
        envs.append(NavigationEnv(scene=bathroom, goals=goals))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < bathroom.observations.nbytes / 4  # no env copies the (N, 84, 84, 3) table
    for env in envs:
        assert env.scene.observations is bathroom.observations
    assert np.shares_memory(envs[0].scene.observations, envs[1].scene.observations)
    assert not bathroom.observations.flags.writeable


def test_stable_baselines3_a2c_trains_unmodified():
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    torch.set_num_threads(2)
    env = gym.make("mgvn/Bathroom-v0")
    model = sb3.A2C("MultiInputPolicy", env, n_steps=5, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))


def test_scene_and_goals_of_the_wrong_kind():
    with pytest.raises(TypeError, match=r"scene must be a SceneGraph .* got str 'x'"):
        gym.make("mgvn/Bathroom-v0", scene="x")
    with pytest.raises(TypeError, match=r"goals must be a list of goal state ids \(or None\), got int 5"):
        gym.make("mgvn/Bathroom-v0", goals=5)
    with pytest.raises(TypeError, match="goals must be a list"):
        gym.make("mgvn/Bathroom-v0", goals="12")


def test_bool_action_refused(bathroom):
    env = NavigationEnv(scene=bathroom)
    env.reset(seed=0, options={"start": 17, "goal_index": 0})
    for bad in (True, False, np.bool_(True), np.array(True)):
        with pytest.raises(TypeError, match=r"action must be an integer 0 .* got the bool"):
            env.step(bad)
    assert env.state == 17  # nothing was taken
    env.step(np.int64(1))  # numpy integers are actions
    assert env.state == bathroom.transitions[17, 1]


def test_start_on_the_goal_or_cut_off_from_it_refused(bathroom):
    env = NavigationEnv(scene=bathroom, num_goals=2)
    goal = int(env.goals[0])
    with pytest.raises(ValueError, match=rf"start {goal} is the goal {goal}: no episode starts on its goal"):
        env.reset(options={"start": goal, "goal": goal})
    with pytest.raises(ValueError, match="no episode starts on its goal"):
        env.reset(options={"start": goal, "goal_index": 0})
    cut_off = bathroom.distances.copy()
    other = int(np.flatnonzero(cut_off[:, goal] > 0)[0])
    cut_off[other, goal] = -1  # as in an imported scene of several parts
    env.scene = SceneGraph(bathroom.name, bathroom.observations, bathroom.transitions, cut_off, bathroom.cells,
                           bathroom.headings, bathroom.goal_candidates)
    with pytest.raises(ValueError, match=rf"start {other} cannot reach the goal {goal}"):
        env.reset(options={"start": other, "goal": goal})


def test_batched_refuses_bool_and_out_of_range_actions(bathroom):
    env = BatchedNavigation(bathroom, bathroom.choose_goals(2), 4, seed=0)
    before = env.state.copy()
    with pytest.raises(TypeError, match=r"actions must be an integer array of shape \(4,\).* got bool"):
        env.step(np.array([True, False, True, True]))
    with pytest.raises(TypeError, match=r"shape \(4,\)"):
        env.step(np.zeros(3, dtype=np.int64))
    for bad in ([0, 1, 3, 0], [0, -1, 2, 0]):
        with pytest.raises(ValueError, match="actions must be 0 .* got values from"):
            env.step(np.array(bad))
    np.testing.assert_array_equal(env.state, before)  # nothing was stepped
    env.step(np.array([0, 1, 2, 0], dtype=np.int32))
