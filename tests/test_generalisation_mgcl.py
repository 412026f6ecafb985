"""MgCl in the generalisation learner (``GeneralisationConfig(mgcl=True)``).

The relabelled samples of a constructed rollout against hand-written ones, the heads on another
target against an unroll with that target, one update's loss against the sum of its terms, and
the run's name and identity (stored runs keep theirs).
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mgvn.a3c import a3c_losses, n_step_returns
from mgvn.generalisation import train as gtrain
from mgvn.generalisation.net import build_variant
from mgvn.generalisation.train import EpisodeBuffer, GeneralisationConfig, mgcl_goal_sets, mgcl_samples, room_set
from mgvn.runner import identity_hash, run_identity, run_name
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room

ROOT = Path(__file__).resolve().parents[1]


def test_the_relabelled_samples_of_a_constructed_rollout():
    goals_global = np.array([10, 11, 20, 21])  # room 0 has slots 0, 1; room 1 slots 2, 3
    goal_sets = mgcl_goal_sets(np.array([0, 0, 1, 1]), np.array([0, 1]))
    assert [g.tolist() for g in goal_sets] == [[0, 1], [2, 3]]
    # env 0 acts for 10: passes 11 at t=1, the episode ends at t=3, passes 11 again at t=4,
    # then reaches 20 (another room's target: no sample)
    # env 1 acts for 20: passes 21 at t=0, reaches its own target 20 at t=2 (no sample), 21 at t=3
    next_states = np.array([[5, 21], [11, 3], [6, 20], [7, 21], [11, 4], [20, 5]])
    goal_slots = np.array([[0, 2]] * 6)
    dones = np.zeros((6, 2), bool)
    dones[3, 0] = dones[2, 1] = True
    steps, envs, slots, returns = mgcl_samples(next_states, goal_slots, dones, goals_global, goal_sets, 0.9)
    got = sorted(zip(envs.tolist(), steps.tolist(), slots.tolist(), returns.tolist()))
    want = [(0, 0, 1, 0.9), (0, 1, 1, 1.0), (0, 4, 1, 1.0), (1, 0, 3, 1.0), (1, 3, 3, 1.0)]
    assert [g[:3] for g in got] == [w[:3] for w in want]
    assert [g[3] for g in got] == pytest.approx([w[3] for w in want], rel=1e-6)
    assert returns.dtype == torch.float32 and steps.dtype == torch.long
    none = mgcl_samples(np.array([[5, 6]]), np.array([[0, 2]]), np.zeros((1, 2), bool), goals_global, goal_sets, 0.9)
    assert all(len(x) == 0 for x in none)


@pytest.mark.parametrize("variant", ["a3c", "a3c+loop+mapper"])
def test_the_heads_on_another_target_are_the_unroll_with_that_target(variant):
    torch.manual_seed(2)
    net = build_variant(variant, feature_dim=24)
    T, B = 5, 3
    f_s, f_g, other = torch.randn(T, B, 24), torch.randn(T, B, 24), torch.randn(24)
    prev, reset = torch.randint(-1, 3, (T, B)), torch.rand(T, B) < 0.3
    state = net.initial_state(B)
    *_, free = net.unroll_batched(f_s, net.goal_projection(f_g), prev, state, reset, return_goal_free=True)
    want_logits, want_values, _, _ = net.unroll(f_s, other.expand(T, B, 24), prev, state, reset)
    t, b = torch.tensor([0, 2, 4, 4]), torch.tensor([1, 0, 2, 0])
    logits, values = net.heads(free.rows(t, b), net.goal_projection(other).expand(len(t), -1))
    torch.testing.assert_close(logits, want_logits[t, b], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(values, want_values[t, b], rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def tiny_rooms():
    return [build_graph(small_room(4, 3, s)) for s in (0, 1)]


def test_one_update_adds_the_relabelled_terms_to_the_a3c_loss(tiny_rooms):
    cfg = GeneralisationConfig(method="gen-a3c", rooms=2, envs=4, num_goals=3, t_max=40, mgcl=True)
    scene_set, feats, goals = room_set(cfg, tiny_rooms)
    env = gtrain.MultiSceneNavigation(scene_set, goals, cfg.envs, seed=0)
    torch.manual_seed(0)
    net = gtrain.network(cfg)
    episodes = EpisodeBuffer(cfg.envs, len(feats))
    state, prev, starts = net.initial_state(cfg.envs), torch.full((cfg.envs,), -1, dtype=torch.long), \
        torch.ones(cfg.envs, dtype=torch.bool)
    r, *_ = gtrain._rollout_batched(net, env, feats, env.goals, state, prev, starts, episodes,
                                    torch.Generator().manual_seed(0), cfg)
    np.testing.assert_array_equal(r["next_states"].numpy()[:-1][~r["dones"].numpy()[:-1]],
                                  r["states"].numpy()[1:][~r["dones"].numpy()[:-1]])  # the state the next step is in
    steps, envs, slots, returns = mgcl_samples(r["next_states"].numpy(), r["goal_slots"].numpy(), r["dones"].numpy(),
                                               env.goals, r["goal_sets"], cfg.gamma)
    assert len(steps) > 0, "a 40-step rollout in a 12-cell room passes other targets"
    assert (env.goal_scene[slots.numpy()] == env.scene_of_env[envs.numpy()]).all()  # own room's targets only
    def unroll_for(e, target):  # environment e's rollout acted for ``target`` throughout: (T,) logits, values
        one = type(r["start_state"])(*(None if x is None else x[e:e + 1] for x in r["start_state"]))
        lg, v, _, _ = net.unroll(feats[r["states"][:, e:e + 1]], feats[int(target)].expand(cfg.t_max, 1, -1),
                                 r["prev_actions"][:, e:e + 1], one, r["reset"][:, e:e + 1])
        return lg[:, 0], v[:, 0]

    with torch.no_grad():  # the loss by hand: the rollout's terms plus the relabelled ones, per rollout sample
        logits, values, _, _ = net.unroll(feats[r["states"]], feats[r["goals"]], r["prev_actions"], r["start_state"],
                                          r["reset"])
        pl, vl, en = a3c_losses(logits, values, r["actions"], n_step_returns(r["rewards"], r["dones"], r["bootstrap"],
                                                                             cfg.gamma))
        outs = [unroll_for(int(e), env.goals[int(s)]) for e, s in zip(envs, slots)]
        lg = torch.stack([o[0][t] for o, t in zip(outs, steps)])
        vv = torch.stack([o[1][t] for o, t in zip(outs, steps)])
        rpl, rvl, ren = a3c_losses(lg, vv, r["actions"][steps, envs], returns)
        want = ((pl + rpl) + cfg.value_coef * (vl + rvl) - cfg.ent_coef * (en + ren)) / r["actions"].numel()
    optimizers, _ = gtrain._optimizers(cfg, net, flat=True)
    flat = tuple(gtrain.FlatGradients(list(net.parameters())) for _ in range(2))
    stats = gtrain.update_batched(net, cfg, r, feats, episodes, optimizers, np.random.default_rng(0), env.goals, flat)
    assert stats["relabelled"] == len(steps)
    assert stats["loss"] == pytest.approx(float(want), rel=1e-5, abs=1e-7)


def test_a_short_mgcl_run_trains_and_is_named_apart(tiny_rooms, tmp_path):
    cfg = GeneralisationConfig(method="gen-a3c+loop+mapper", rooms=2, envs=4, num_goals=3, total_frames=400,
                               mgcl=True, threads_per_worker=1)
    res = gtrain.train(cfg, checkpoint=tmp_path / "c.pt", progress=False, rooms=tiny_rooms)
    assert res.frames >= 400 and res.stats["relabelled"] > 0
    assert run_name(cfg) == "rooms2_3goals_gen-a3c+loop+mapper_mgcl_seed0"
    assert run_identity(cfg)["mgcl"] is True
    with pytest.raises(ValueError, match="batched learner only"):
        gtrain.train(cfg, implementation="stepwise", rooms=tiny_rooms)


def test_runs_without_mgcl_keep_their_name_and_identity():
    cfg = GeneralisationConfig(method="gen-a3c", rooms=12, seed=0, total_frames=500_000)
    assert run_name(cfg) == "rooms12_5goals_gen-a3c_seed0"
    assert "mgcl" not in run_identity(cfg)
    stored = json.loads((ROOT / "results/fig8-500k/rooms12_5goals_gen-a3c_seed0.json").read_text())
    mine = GeneralisationConfig(**{k: v for k, v in stored["config"].items()
                                   if k in GeneralisationConfig.__dataclass_fields__})
    assert identity_hash(run_identity(mine, stored["eval_frames"], stored["eval_episodes_per_goal"])) == \
        stored["config_hash"]
