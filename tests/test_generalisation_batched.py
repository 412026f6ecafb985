"""The batched generalisation learner computes what the stepwise one does (``train(implementation=...)``).

Each piece against its stepwise counterpart: the loop labels from one table against the
per-environment tracker, the episode buffer against the episode lists, the target half of the
pair layer taken once against the pair layer on ``concat(f_s, f_g)``, the batched unroll against
the step-by-step one, and one rollout and update of each learner from the same seed and weights.
"""

import copy

import numpy as np
import pytest
import torch

from mgvn.generalisation import train as gtrain
from mgvn.generalisation.loop_closure import LoopClosureTable, LoopClosureTracker, loop_closure_labels
from mgvn.generalisation.net import VARIANTS, build_variant
from mgvn.generalisation.train import EpisodeBuffer, Episodes, GeneralisationConfig, room_set
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room


@pytest.fixture(scope="module")
def tiny_rooms():
    return [build_graph(small_room(4, 3, s)) for s in (0, 1)]


def _walks(batch=6, steps=1500, num_states=300, seed=0):
    """Random walks with long and short revisits (gaps past 100) and random episode starts."""
    rng = np.random.default_rng(seed)
    states = np.cumsum(rng.integers(-1, 2, (steps, batch)), axis=0) % num_states
    states[rng.random((steps, batch)) < 0.05] = rng.integers(0, num_states)  # jumps: far revisits
    starts = rng.random((steps, batch)) < 0.003
    starts[0] = True
    return states, starts


def test_the_loop_table_labels_as_the_tracker_and_as_one_episode_at_a_time():
    states, starts = _walks()
    tracker, table = LoopClosureTracker(states.shape[1]), LoopClosureTable(states.shape[1], 300)
    got = np.stack([table.step(s, r) for s, r in zip(states, starts)])
    want = np.stack([tracker.step(s, r) for s, r in zip(states, starts)])
    np.testing.assert_array_equal(got, want)
    assert set(np.unique(got)) == {0, 1, 2, 3}  # every class is exercised
    b = 0  # env 0's last episode, labelled alone
    first = np.flatnonzero(starts[:, b])[-1]
    np.testing.assert_array_equal(got[first:, b], loop_closure_labels(states[first:, b]))


def test_the_episode_buffer_keeps_the_episode_lists_states_and_labels_as_it_grows():
    states, starts = _walks(batch=4, steps=700, seed=1)
    lists, buf = Episodes(4), EpisodeBuffer(4, 300, capacity=8)  # capacity 8: it grows many times
    for s, r in zip(states, starts):
        np.testing.assert_array_equal(buf.step(s, r), lists.step(s, r))
        assert [x.tolist() for x in buf.states] == lists.states


def test_the_target_half_taken_once_gives_the_pair_layer_on_state_and_target():
    torch.manual_seed(0)
    net = build_variant("a3c+mapper", feature_dim=40)
    f_s, goals = torch.randn(7, 5, 40), torch.randn(3, 40)
    slots = torch.randint(0, 3, (7, 5))
    cached = net.goal_projection(goals)  # (3, 512): once per target
    torch.testing.assert_close(net.pair_projected(f_s, cached[slots]), net.pair(f_s, goals[slots]),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_act_and_the_batched_unroll_are_step_and_unroll(variant):
    torch.manual_seed(1)
    net = build_variant(variant, feature_dim=24)
    T, B = 6, 5
    f_s, f_g = torch.randn(T, B, 24), torch.randn(T, B, 24)
    prev, reset = torch.randint(-1, 3, (T, B)), torch.rand(T, B) < 0.3
    state = net.initial_state(B)
    state = type(state)(*(None if x is None else torch.randn_like(x) for x in state))
    a = net.unroll(f_s, f_g, prev, state, reset)
    b = net.unroll_batched(f_s, net.goal_projection(f_g), prev, state, reset)
    for x, y in zip([*a[:3], *a[3]], [*b[:3], *b[3]]):
        assert (x is None) == (y is None)
        if x is not None:
            torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-6)
    one = net.step(f_s[0], f_g[0], prev[0], state, reset[0])
    other = net.act(f_s[0], net.goal_projection(f_g[0]), prev[0], state, reset[0])
    for x, y in zip(one[:2], other[:2]):
        torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-6)
    # gradients through the batched unroll are those through the stepwise one
    params = list(net.parameters())
    ga = torch.autograd.grad(a[0].square().sum() + a[1].sum(), params, allow_unused=True)
    gb = torch.autograd.grad(b[0].square().sum() + b[1].sum(), params, allow_unused=True)
    with torch.no_grad():  # the input projections as acting computed them, reused: the same gradients
        acted = net.inputs(f_s, prev, reset)
    c = net.unroll_batched(f_s, net.goal_projection(f_g), prev, state, reset, reuse=acted)
    gc = torch.autograd.grad(c[0].square().sum() + c[1].sum(), params, allow_unused=True)
    for x, y, z in zip(ga, gb, gc):
        assert (x is None) == (z is None)
        if x is not None:
            torch.testing.assert_close(z, x, rtol=1e-4, atol=1e-6)
    for x, y in zip(ga, gb):
        assert (x is None) == (y is None)
        if x is not None:
            torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("method", ["gen-a3c", "gen-a3c+loop+mapper", "gen-a3c+invdm", "gen-a3c+mapper:joint"])
def test_one_rollout_and_update_of_each_learner_agree(tiny_rooms, method):
    method, _, aux_update = method.partition(":")
    cfg = GeneralisationConfig(method=method, rooms=2, envs=4, num_goals=2, t_max=6,
                               aux_update=aux_update or "alternate")
    scene_set, feats, goals = room_set(cfg, tiny_rooms)
    out = {}
    for name, rollout, memory in (("stepwise", gtrain._rollout, lambda: Episodes(cfg.envs)),
                                  ("batched", gtrain._rollout_batched, lambda: EpisodeBuffer(cfg.envs, len(feats)))):
        env = gtrain.MultiSceneNavigation(scene_set, goals, cfg.envs, seed=0)
        torch.manual_seed(0)
        net = gtrain.network(cfg)
        episodes = memory()
        state, prev, starts = (net.initial_state(cfg.envs), torch.full((cfg.envs,), -1, dtype=torch.long),
                               torch.ones(cfg.envs, dtype=torch.bool))
        gen = torch.Generator().manual_seed(0)
        for _ in range(3):  # three rollouts: the last starts mid-episode with a carried state
            r, state, prev, starts = rollout(net, env, feats, env.goals, state, prev, starts, episodes, gen, cfg)
        rng = np.random.default_rng(3)
        if name == "batched":  # as train() runs it: parameters, statistics and gradients each one flat tensor
            optimizers, square_avg = gtrain._optimizers(cfg, net, flat=True)
            flat = tuple(gtrain.FlatGradients(list(net.parameters())) for _ in range(2))
            stats = gtrain.update_batched(net, cfg, r, feats, episodes, optimizers, rng, env.goals, flat)
        else:
            optimizers, square_avg = gtrain._optimizers(cfg, net)
            stats = gtrain.update(net, cfg, r, feats, episodes, optimizers, rng)
        out[name] = r, stats, [p.detach().clone() for p in net.parameters()], copy.deepcopy(square_avg)
    (ra, sa, pa, va), (rb, sb, pb, vb) = out["stepwise"], out["batched"]
    for k in ("states", "goals", "actions", "prev_actions", "rewards", "dones", "reset", "loop_labels"):
        torch.testing.assert_close(rb[k], ra[k].to(rb[k].dtype), rtol=0, atol=0, msg=k)
    torch.testing.assert_close(rb["bootstrap"], ra["bootstrap"], rtol=1e-5, atol=1e-6)
    assert rb["reached"] == ra["reached"] and (rb["per_room"] == ra["per_room"]).all()
    assert sa.keys() == sb.keys()
    for k in sa:  # the norms are float32 sums of ~4.7M squares, in another order
        assert sb[k] == pytest.approx(sa[k], rel=5e-4 if k.endswith("grad_norm") else 1e-4, abs=1e-6), k
    for x, y in zip(pa + va[0] + va[1], pb + vb[0] + vb[1]):
        torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-6)


def test_an_unknown_implementation_is_refused():
    with pytest.raises(ValueError, match="implementation must be one of batched, stepwise"):
        gtrain.train(GeneralisationConfig(), implementation="fast")
