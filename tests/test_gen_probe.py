"""The linear probes of the frozen features (mgvn.generalisation.probe), on constructed data and a tiny room."""

import numpy as np
import pytest

from mgvn.generalisation import probe
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room


@pytest.fixture(scope="module")
def room():
    return build_graph(small_room(4, 3, 0))


def test_ridge_path_matches_the_normal_equations_in_primal_and_dual_form():
    rng = np.random.default_rng(0)
    for n, D in ((40, 10), (10, 40)):
        X, Y, Xp = rng.normal(size=(n, D)), rng.normal(size=(n, 2)), rng.normal(size=(5, D))
        mu, sd = X.mean(0), X.std(0) + 1e-6
        Z = (X - mu) / sd
        w = np.linalg.solve(Z.T @ Z + 3.0 * np.eye(D), Z.T @ (Y - Y.mean(0)))
        np.testing.assert_allclose(probe.ridge_fit_predict(X, Y, Xp, 3.0), Y.mean(0) + (Xp - mu) / sd @ w, atol=1e-8)


def test_features_that_linearly_encode_the_pose_give_r2_near_one_and_noise_near_zero(room):
    rng = np.random.default_rng(1)
    pos, head = probe.pose_labels(room)
    code = np.column_stack([pos, head])  # (N, 6): position and one-hot heading
    mixed = code @ rng.normal(size=(6, 64)) + 1e-3 * rng.normal(size=(room.num_states, 64))
    good = probe.pose_probe(mixed, room)
    assert good["position_r2"] > 0.99 and good["heading_accuracy"] > 0.95
    noise = probe.pose_probe(rng.normal(size=(room.num_states, 64)), room)
    assert noise["position_r2"] < 0.2 and noise["heading_accuracy"] < 0.6
    floor = probe.pose_probe(mixed, room, shuffle_labels=True)  # the encoding is there, the labels are not
    assert floor["position_r2"] < 0.2


def test_fit_probe_scores_held_out_rows_only_and_the_shuffled_floor_finds_nothing():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(400, 30))
    y = X @ rng.normal(size=30)
    fit, test = probe.split_states(400, 0.25, 0)
    assert not set(fit) & set(test) and len(fit) + len(test) == 400
    assert probe.fit_probe(X, y, fit, test)["score"] > 0.99
    assert probe.fit_probe(X, y, fit, test, shuffle_labels=True)["score"] < 0.15


def test_a_distance_code_in_the_features_is_found_and_pure_noise_is_not(room):
    rng = np.random.default_rng(3)
    targets = room.choose_goals(3, 0)
    # features that hold each state's distance to every target (plus noise): a linear read-out of
    # concat(f_s, f_t) with the target's one-hot can then recover d(s, t) only through products,
    # so the concat+product map must find it
    d = np.where(room.distances[:, targets] < 0, 0, room.distances[:, targets]).astype(float)
    onehot = np.zeros((room.num_states, 3))
    onehot[targets, np.arange(3)] = 1.0
    feats = np.column_stack([d, onehot, 1e-3 * rng.normal(size=(room.num_states, 4))])
    prod = probe.distance_probe([feats], [room], [targets], "concat+product", components=None)
    assert prod["distance_r2"] > 0.95
    noise = probe.distance_probe([rng.normal(size=(room.num_states, 16))], [room], [targets], "concat", components=None)
    assert noise["distance_r2"] < 0.2
    shuffled = probe.distance_probe([feats], [room], [targets], "concat+product", components=None, shuffle_labels=True)
    assert shuffled["distance_r2"] < 0.2


def test_distance_pairs_are_every_state_and_target_with_their_shortest_path(room):
    targets = room.choose_goals(2, 0)
    s, t, d, _ = probe.distance_pairs(np.zeros((room.num_states, 1)), room, targets)
    assert len(s) == room.num_states * 2
    np.testing.assert_array_equal(d, room.distances[s, t])


def test_pixel_features_average_the_view_down(room):
    px = probe.pixel_features(room, 21)
    assert px.shape == (room.num_states, 21 * 21 * 3)
    np.testing.assert_allclose(px[0, :3], room.observations[0, :4, :4].reshape(-1, 3).mean(0) / 255, rtol=1e-5)
