"""The graph of views: transitions, distances, unique views, goal candidates, disk cache."""

from __future__ import annotations

import hashlib
import shutil
import time
from collections import deque

import numpy as np
import pytest

import mgvn.scenes.graph as graph_mod
from mgvn.scenes import load_scene
from mgvn.scenes.graph import MIN_GOAL_CONTENT, MIN_GOAL_OBJECTS, MOVE_FORWARD, ROTATE_LEFT, ROTATE_RIGHT, cache_path
from mgvn.scenes.render import render_view, view_content
from mgvn.scenes.spec import HEADING_VECTORS


def bfs(transitions: np.ndarray, source: int) -> list[int]:
    """Fewest actions from ``source`` to every state, in plain Python (-1 unreachable)."""
    dist = [-1] * len(transitions)
    dist[source] = 0
    q = deque([source])
    while q:
        s = q.popleft()
        for t in transitions[s].tolist():
            if dist[t] < 0:
                dist[t] = dist[s] + 1
                q.append(t)
    return dist


def test_tables(any_scene):
    g = any_scene
    N = g.num_states
    assert g.observations.shape == (N, 84, 84, 3) and g.observations.dtype == np.uint8
    assert g.transitions.shape == (N, 3) and g.distances.shape == (N, N) and g.distances.dtype == np.int16
    assert g.cells.shape == (N, 2) and g.headings.shape == (N,) and N == 4 * len(g.spec.free_cells)
    assert not g.spec.blocked[g.cells[:, 0], g.cells[:, 1]].any()
    np.testing.assert_allclose(g.poses[:, :2], (g.cells + 0.5) * 0.5)
    assert g.state_of(g.cells[7], g.headings[7]) == 7
    with pytest.raises(ValueError, match="no free pose"):
        g.state_of((-1, 0), 0)


def test_turns_are_reversible_and_moves_follow_the_heading(any_scene):
    T, s = any_scene.transitions, np.arange(any_scene.num_states)
    np.testing.assert_array_equal(T[T[s, ROTATE_LEFT], ROTATE_RIGHT], s)
    np.testing.assert_array_equal(T[T[s, ROTATE_RIGHT], ROTATE_LEFT], s)
    four = s
    for _ in range(4):
        four = T[four, ROTATE_RIGHT]
    np.testing.assert_array_equal(four, s)
    assert (any_scene.headings[T[s, ROTATE_RIGHT]] == (any_scene.headings + 1) % 4).all()
    nxt = T[s, MOVE_FORWARD]
    moved = nxt != s
    step = any_scene.cells[nxt] - any_scene.cells
    np.testing.assert_array_equal(step[moved], HEADING_VECTORS[any_scene.headings[moved]])
    # a blocked move is blocked because the cell ahead is furniture or outside the room
    ahead = any_scene.cells[~moved] + HEADING_VECTORS[any_scene.headings[~moved]]
    spec = any_scene.spec
    inside = (ahead[:, 0] >= 0) & (ahead[:, 0] < spec.width) & (ahead[:, 1] >= 0) & (ahead[:, 1] < spec.depth)
    assert spec.blocked[ahead[inside, 0], ahead[inside, 1]].all()
    assert moved.any() and (~moved).any()


def test_distances_agree_with_bfs(any_scene):
    g = any_scene
    rng = np.random.default_rng(0)
    for source in rng.choice(g.num_states, 5, replace=False):
        np.testing.assert_array_equal(g.distances[source], bfs(g.transitions, int(source)))
    assert (g.distances >= 0).all()  # one connected room
    assert (np.diagonal(g.distances) == 0).all()


def test_no_two_states_share_an_image(any_scene):
    digests = {hashlib.sha1(o.tobytes()).hexdigest() for o in any_scene.observations}
    assert len(digests) == any_scene.num_states


def test_goal_candidates_exclude_blank_walls(any_scene):
    g = any_scene
    cand = np.zeros(g.num_states, dtype=bool)
    cand[g.goal_candidates] = True
    assert 0.2 * g.num_states < cand.sum() < g.num_states  # many goals, but not every view
    assert (g.content[cand] >= MIN_GOAL_CONTENT).all()
    assert (g.content[~cand] < MIN_GOAL_CONTENT).any()
    # re-derive from the renderer: a view that is nearly all wall, floor and ceiling is never a goal
    rng = np.random.default_rng(1)
    for s in rng.choice(g.num_states, 12, replace=False):
        _, ids = render_view(g.spec, tuple(g.cells[s]), int(g.headings[s]), return_ids=True)
        frac, objects = view_content(g.spec, ids)
        assert np.isclose(frac, g.content[s])
        assert cand[s] == (frac >= MIN_GOAL_CONTENT and objects >= MIN_GOAL_OBJECTS)
    blank = np.flatnonzero(g.content == 0)
    assert len(blank) and not np.isin(blank, g.goal_candidates).any()


def test_shortest_path_length_equals_distance(any_scene):
    g = any_scene
    rng = np.random.default_rng(2)
    for _ in range(20):
        start, goal = (int(v) for v in rng.choice(g.num_states, 2, replace=False))
        path = g.shortest_path(start, goal)
        assert len(path) == g.distances[start, goal]
        s = start
        for a in path:
            s = int(g.transitions[s, a])
        assert s == goal
    assert g.shortest_path(5, 5) == []


def test_choose_goals_spread_and_errors(bathroom):
    goals = bathroom.choose_goals(4, seed=3)
    assert len(set(goals.tolist())) == 4 and np.isin(goals, bathroom.goal_candidates).all()
    np.testing.assert_array_equal(goals, bathroom.choose_goals(4, seed=3))
    with pytest.raises(ValueError, match="num_goals must be in"):
        bathroom.choose_goals(0)
    with pytest.raises(ValueError, match="num_goals must be in"):
        bathroom.choose_goals(len(bathroom.goal_candidates) + 1)


# --------------------------------------------------------------------------------- cache

@pytest.fixture
def private_cache(tmp_path, monkeypatch, bathroom):
    """A cache directory holding only a copy of the Bathroom-0 cache file, and an empty memo."""
    src = cache_path(bathroom.spec)
    monkeypatch.setenv("MGVN_CACHE", str(tmp_path))
    monkeypatch.setattr(graph_mod, "_MEMO", {})
    dst = cache_path(bathroom.spec)
    assert dst.parent == tmp_path
    shutil.copy(src, dst)
    return dst


def assert_same(a, b):
    for f in ("observations", "transitions", "distances", "cells", "headings", "goal_candidates"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_cache_second_load_is_fast_and_equal(private_cache, bathroom):
    t = time.perf_counter()
    g = load_scene("Bathroom", 0)
    assert time.perf_counter() - t < 1.0  # from disk
    assert_same(g, bathroom)
    assert load_scene("Bathroom", 0) is g  # then from memory
    assert not g.observations.flags.writeable


@pytest.mark.parametrize("damage", ["truncate", "garbage", "changed"])
def test_damaged_cache_file_is_rebuilt(private_cache, bathroom, damage):
    if damage == "truncate":
        data = private_cache.read_bytes()
        private_cache.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        private_cache.write_bytes(b"not a scene" * 100)
    else:  # well-formed, but its tables are not this scene's
        with np.load(private_cache) as z:
            arrays = dict(z)
        arrays["transitions"] = np.roll(arrays["transitions"], 1, axis=0)
        np.savez(private_cache, **arrays)
    g = load_scene("Bathroom", 0)
    assert_same(g, bathroom)
    with np.load(private_cache) as z:  # and the file on disk is good again
        np.testing.assert_array_equal(z["transitions"], bathroom.transitions)


def test_cache_key_follows_the_code(private_cache, bathroom, monkeypatch):
    monkeypatch.setattr(graph_mod, "_code_digest", lambda: "0123456789ab")
    assert cache_path(bathroom.spec) != private_cache
    assert cache_path(bathroom.spec).name.endswith("-0123456789ab.npz")
