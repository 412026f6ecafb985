"""The generalisation model's pure parts: loop-closure labels, matching labels and pairs, the Fig. 3 network."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mgvn.generalisation import (VARIANTS, LoopClosureTracker, build_variant, class_weights, loop_closure_labels,
                                 loop_closure_loss, matching_label, matching_labels, matching_loss,
                                 sample_matching_pairs)
from mgvn.generalisation.loop_closure import one_hot_actions
from mgvn.invdm import invdm_batch, invdm_loss

D = 16  # a small feature size keeps the network tests fast


def revisit_after(gap: int) -> list[int]:
    """State 0, then ``gap - 1`` distinct other states, then state 0 again."""
    return [0, *range(1, gap), 0]


# ---------------------------------------------------------------------------------- loop closure (Eq. 6)

def test_first_visits():
    np.testing.assert_array_equal(loop_closure_labels([5, 6, 7, 8]), [3, 3, 3, 3])
    assert loop_closure_labels([]).shape == (0,)


@pytest.mark.parametrize("gap, label", [(1, 0), (9, 0), (10, 1), (100, 1), (101, 2), (250, 2)])
def test_revisit_classes_at_the_boundaries(gap, label):
    labels = loop_closure_labels(revisit_after(gap))
    assert labels[-1] == label
    assert (labels[:-1] == 3).all()  # everything before was a first visit


def test_the_gap_counts_from_the_last_visit():
    # 0 at steps 0, 150 and 155: the third visit is 5 steps after the second (class 0), not 155 after the first
    states = [0, *range(1, 150), 0, 201, 202, 203, 204, 0]
    labels = loop_closure_labels(states)
    assert labels[150] == 2 and labels[155] == 0
    # standing still (a blocked move) is a revisit after one step
    np.testing.assert_array_equal(loop_closure_labels([4, 4, 4]), [3, 0, 0])


def test_the_tracker_agrees_with_the_labels_and_resets():
    rng = np.random.default_rng(0)
    episodes = [rng.integers(0, 12, size=n) for n in (40, 7, 130)]
    tr = LoopClosureTracker(batch=2)
    # env 0 runs the three episodes back to back; env 1 runs a single long one
    flat0 = np.concatenate(episodes)
    starts = np.zeros(len(flat0), bool)
    starts[np.cumsum([0, 40, 7])] = True
    flat1 = rng.integers(0, 200, size=len(flat0))
    got = np.array([tr.step([flat0[t], flat1[t]], [starts[t], t == 0]) for t in range(len(flat0))])
    np.testing.assert_array_equal(got[:, 0], np.concatenate([loop_closure_labels(e) for e in episodes]))
    np.testing.assert_array_equal(got[:, 1], loop_closure_labels(flat1))


def test_loop_loss_is_the_cross_entropy_of_eq6():
    logits = torch.tensor([[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 3.0], [9.0, 9.0, 9.0, 9.0]])
    labels = torch.tensor([0, 3, 1])
    valid = torch.tensor([True, True, False])
    loss, acc, n = loop_closure_loss(logits, labels, valid)
    want = -(math.log(math.e ** 2 / (math.e ** 2 + 3)) + math.log(math.e ** 3 / (1 + math.e + 1 + math.e ** 3))) / 2
    assert n == 2 and acc == 1.0 and float(loss) == pytest.approx(want, rel=1e-6)
    w = class_weights(np.array([0, 0, 0, 3]))
    assert torch.allclose(w, torch.tensor([0.5, 0, 0, 1.5]))
    wl, _, _ = loop_closure_loss(logits[:2], labels[:2], class_weights=w)  # weighted mean of the two terms
    t0, t3 = -math.log(math.e ** 2 / (math.e ** 2 + 3)), -math.log(math.e ** 3 / (2 + math.e + math.e ** 3))
    assert float(wl) == pytest.approx((0.5 * t0 + 1.5 * t3) / 2.0, rel=1e-6)
    assert loop_closure_loss(logits, labels, torch.zeros(3, dtype=torch.bool))[2] == 0


def test_previous_action_one_hot_has_no_action_before_the_first_step():
    np.testing.assert_array_equal(one_hot_actions(torch.tensor([-1, 0, 2])).numpy(),
                                  [[0, 0, 0], [1, 0, 0], [0, 0, 1]])


# ---------------------------------------------------------------------------------- matching (Eq. 7)

@pytest.mark.parametrize("d, label", [(0, 0), (9, 0), (10, 1), (29, 1), (30, 2), (500, 2)])
def test_matching_label_boundaries(d, label):
    assert matching_label(d) == label
    assert matching_labels(np.array([d, d]))[0] == label


def test_balanced_pairs_come_from_the_episode_with_their_step_distance():
    rng = np.random.default_rng(0)
    states = np.arange(100, 300)  # all distinct, so a state's step is state - 100
    a, b, labels = sample_matching_pairs(states, 6000, rng)
    assert np.isin(a, states).all() and np.isin(b, states).all()
    np.testing.assert_array_equal(labels, matching_labels(np.abs(a - b)))
    np.testing.assert_allclose(np.bincount(labels, minlength=3) / len(labels), [1 / 3] * 3, atol=0.03)
    assert (a > b).mean() == pytest.approx(0.5, abs=0.03) and (a == b).any()
    # a short episode holds only the classes it can
    _, _, short = sample_matching_pairs(states[:15], 500, rng)
    assert set(short.tolist()) == {0, 1}
    _, _, one = sample_matching_pairs(states[:1], 5, rng)
    assert (one == 0).all()
    # uniform pairs: mostly far apart
    _, _, uni = sample_matching_pairs(states, 6000, rng, balanced=False)
    assert (uni == 2).mean() > 0.6


def test_matching_loss_is_the_cross_entropy_of_eq7():
    logits = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    loss, acc = matching_loss(logits, torch.tensor([1, 2]))
    want = -(math.log(1 / (math.e + 2)) + math.log(math.e ** 2 / (2 + math.e ** 2))) / 2
    assert float(loss) == pytest.approx(want, rel=1e-6) and acc == 0.5


# ---------------------------------------------------------------------------------- the network (Fig. 3)

@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_fig8_model_runs(variant):
    torch.manual_seed(0)
    net = build_variant(variant, feature_dim=D)
    assert net.variant == variant
    T, B = 5, 3
    f_s, f_g = torch.randn(T, B, D), torch.randn(T, B, D)
    prev = torch.randint(-1, 3, (T, B))
    reset = torch.zeros(T, B, dtype=torch.bool)
    reset[0] = True
    logits, value, loop_logits, state = net.unroll(f_s, f_g, prev, net.initial_state(B), reset)
    assert logits.shape == (T, B, 3) and value.shape == (T, B)
    assert (loop_logits is None) == ("loop" not in variant)
    if loop_logits is not None:
        assert loop_logits.shape == (T, B, 4) and state.h_b.shape == (B, 256)
    assert state.h_s.shape == (B, 256)
    # one step of the unroll is the same as step() from the same state
    lg0, v0, _, _ = net.step(f_s[0], f_g[0], prev[0], net.initial_state(B), reset[0])
    assert torch.allclose(lg0, logits[0]) and torch.allclose(v0, value[0])
    if "mapper" in variant:
        assert net.matching_logits(f_s[0], f_g[0]).shape == (B, 3)
    else:
        with pytest.raises(ValueError, match="no matching head"):
            net.matching_logits(f_s[0], f_g[0])
    if "invdm" in variant:
        before, after, labels, valid = invdm_batch(f_s, torch.randint(0, 3, (T, B)), torch.zeros(T, B, dtype=torch.bool),
                                                   None, torch.zeros(B, dtype=torch.long),
                                                   torch.zeros(B, dtype=torch.bool))
        loss, _, n = invdm_loss(net.invdm_logits(before, after), labels, valid)
        assert n == (T - 1) * B and torch.isfinite(loss)
    else:
        with pytest.raises(ValueError, match="no InvDM head"):
            net.invdm_logits(f_s[0], f_g[0])


def test_policy_sizes_follow_fig3():
    net = build_variant("a3c+loop+mapper", feature_dim=D)
    assert (net.lstm.hidden_size, net.fc_1.out_features, net.pair_fc1.out_features, net.pair_fc2.out_features) == (
        256, 128, 512, 256)
    assert net.policy.in_features == 128 + 256 + 64  # vector 1, vector 2, the loop head's FC 64
    assert (net.loop.lstm.hidden_size, net.loop.fc1.out_features, net.loop.fc2.out_features,
            net.loop.out.out_features) == (256, 128, 64, 4)
    assert net.loop.lstm.input_size == D + 3  # f_s and the previous action, not the goal
    assert (net.matcher.fc.out_features, net.matcher.out.out_features) == (64, 3)
    assert build_variant("a3c", feature_dim=D).policy.in_features == 128 + 256
    with pytest.raises(ValueError, match="unknown variant"):
        build_variant("a3c+icm")


def test_the_loop_head_does_not_see_the_goal():
    torch.manual_seed(0)
    net = build_variant("a3c+loop", feature_dim=D)
    f_s, prev, st = torch.randn(2, D), torch.tensor([0, -1]), net.initial_state(2)
    _, _, a, _ = net.step(f_s, torch.randn(2, D), prev, st)
    _, _, b, _ = net.step(f_s, torch.randn(2, D), prev, st)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="needs prev_action"):
        net.step(f_s, f_s, None, st)


def _touched(net, loss) -> set[str]:
    """Names of the top-level parts of ``net`` whose parameters get a non-zero gradient from ``loss``."""
    net.zero_grad(set_to_none=True)
    loss.backward()
    return {n.split(".")[0] for n, p in net.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}


def test_which_layers_each_loss_trains():
    torch.manual_seed(0)
    net = build_variant("a3c+loop+mapper", feature_dim=D)
    T, B = 4, 2
    f_s, f_g = torch.randn(T, B, D), torch.randn(T, B, D)
    prev = torch.randint(0, 3, (T, B))
    # matching (Eq. 7): its own head and the pair layers it shares with vector 2, nothing recurrent
    lc, _ = matching_loss(net.matching_logits(f_s[0], f_g[0]), torch.tensor([0, 2]))
    assert _touched(net, lc) == {"pair_fc1", "pair_fc2", "matcher"}
    # loop closure (Eq. 6): the loop head only
    _, _, loop_logits, _ = net.unroll(f_s, f_g, prev, net.initial_state(B))
    lb, _, _ = loop_closure_loss(loop_logits, torch.randint(0, 4, (T, B)))
    assert _touched(net, lb) == {"loop"}
    # A3C: everything but the matching head, the loop head included (its FC 64 feeds policy and value)
    logits, value, _, _ = net.unroll(f_s, f_g, prev, net.initial_state(B))
    assert _touched(net, logits.logsumexp(-1).sum() + value.sum()) == {"lstm", "fc_1", "pair_fc1", "pair_fc2", "loop",
                                                                       "policy", "value"}
    assert "out" not in {n.split(".")[1] for n, p in net.loop.named_parameters(prefix="loop")
                         if p.grad is not None and p.grad.abs().sum() > 0}  # not the loop classifier


def test_initialisation():
    torch.manual_seed(0)
    net = build_variant("a3c+loop+mapper", feature_dim=D)
    w = net.pair_fc2.weight.detach()
    assert torch.allclose(w @ w.T, 2.0 * torch.eye(256), atol=1e-4)  # orthogonal rows, gain sqrt(2)
    assert float(net.policy.weight.detach().abs().max()) < 0.02 and float(net.value.bias.detach().abs().sum()) == 0
    with torch.no_grad():
        logits, _, _, _ = net.step(torch.randn(4, D), torch.randn(4, D), torch.zeros(4, dtype=torch.long),
                                   net.initial_state(4))
    assert float((logits.softmax(-1) - 1 / 3).abs().max()) < 0.05  # a near-uniform first policy
    assert build_variant("a3c", feature_dim=D, init="pytorch").pair_fc1.bias.detach().abs().sum() > 0
    with pytest.raises(ValueError, match="unknown init"):
        build_variant("a3c", feature_dim=D, init="xavier")


def test_feature_policy_acts_as_the_network_steps_and_follows_new_weights():
    """FeaturePolicy's table look-ups (GeneralisationNet.state_tables) give net.step's logits, resets and previous
    actions included, and a change of the weights (an optimizer's in-place step) rebuilds the tables."""
    import numpy as np
    import torch

    from mgvn.generalisation.net import build_variant
    from mgvn.generalisation.train import FeaturePolicy
    from mgvn.features import scene_features
    from mgvn.scenes.graph import load_scene

    room = load_scene("Bathroom", 0)
    feats = torch.tensor(scene_features(room, "efficientnet-lite0"))
    rng = np.random.default_rng(3)
    for variant in ("a3c", "a3c+loop+mapper"):
        torch.manual_seed(1)
        net = build_variant(variant)
        pol = FeaturePolicy(net, room, greedy=False)
        B = 6
        state, prev, reset = net.initial_state(B), torch.full((B,), -1), torch.ones(B, dtype=torch.bool)
        for t in range(12):
            if t == 6:  # new weights mid-episode: the policy must not act on stale tables
                with torch.no_grad():
                    for p in net.parameters():
                        p.mul_(1.1)
            s, g = rng.integers(0, room.num_states, B), rng.integers(0, room.num_states, B)
            with torch.no_grad():
                ref, _, _, state = net.step(feats[s], feats[g], prev, state, reset)
            got = pol._logits(s, g)
            assert torch.allclose(got, ref, atol=1e-5), (variant, t)
            assert pol.last_logits is got
            prev = torch.from_numpy(rng.integers(0, 3, B))
            pol.prev_action = prev.clone()
            reset = torch.from_numpy(rng.random(B) < 0.3)
            pol.reset(reset.numpy())
