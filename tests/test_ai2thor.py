"""Import of Zhu et al.'s AI2-THOR HDF5 dumps, on small dumps written here in that format."""

from __future__ import annotations

from collections import deque

import h5py
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mgvn.envs import BatchedNavigation, NavigationEnv
from mgvn.evaluation import ShortestPathPolicy, evaluate_episodes
from mgvn.scenes import load_ai2thor_dump
from mgvn.scenes.graph import MOVE_FORWARD, ROTATE_LEFT, ROTATE_RIGHT, UNREACHABLE
from mgvn.scenes.spec import HEADING_VECTORS

# AI2-THOR: rotation 0 looks along +z, 90 along +x (clockwise from above)
THOR_STEP = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}


def make_dump(cells, H=30, W=40, seed=0, origin=(-1.25, 0.75), shuffle=True):
    """Arrays of a dump of the free ``cells`` (list of (i, j)), 4 rotations each, in the dump format.

    Distances are BFS over the dump's four actions, -1 where unreachable.
    """
    rng = np.random.default_rng(seed)
    poses = [(c, r) for c in cells for r in (0, 90, 180, 270)]
    if shuffle:  # a dump's state order owes nothing to ours
        poses = [poses[k] for k in rng.permutation(len(poses))]
    index = {p: s for s, p in enumerate(poses)}
    N = len(poses)
    graph = np.full((N, 4), -1, dtype=np.int64)
    for s, ((i, j), r) in enumerate(poses):
        di, dj = THOR_STEP[r]
        graph[s, 0] = index.get(((i + di, j + dj), r), -1)  # MoveForward
        graph[s, 1] = index[((i, j), (r + 90) % 360)]  # RotateRight
        graph[s, 2] = index[((i, j), (r - 90) % 360)]  # RotateLeft
        graph[s, 3] = index.get(((i - di, j - dj), r), -1)  # MoveBackward
    dist = np.full((N, N), -1, dtype=np.int64)
    for s in range(N):
        dist[s, s] = 0
        q = deque([s])
        while q:
            u = q.popleft()
            for v in graph[u]:
                if v >= 0 and dist[s, v] < 0:
                    dist[s, v] = dist[s, u] + 1
                    q.append(v)
    obs = rng.integers(0, 256, size=(N, H, W, 3), dtype=np.uint8)
    location = np.array([(origin[0] + 0.5 * i, origin[1] + 0.5 * j) for (i, j), _ in poses])
    rotation = np.array([float(r) for _, r in poses])
    return {"observation": obs, "resnet_feature": rng.random((N, 2, 8), dtype=np.float32),
            "location": location, "rotation": rotation, "graph": graph, "shortest_path_distance": dist}


RING = [(i, j) for i in range(3) for j in range(3) if (i, j) != (1, 1)]  # 3x3 room, a pillar in the middle


def write(path, data):
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            f.create_dataset(k, data=v)
    return path


@pytest.fixture
def ring_dump(tmp_path):
    data = make_dump(RING)
    return write(tmp_path / "ring_room.h5", data), data


def test_loads_poses_and_maps_actions(ring_dump):
    path, data = ring_dump
    g = load_ai2thor_dump(path)
    N = len(data["graph"])
    assert g.num_states == N == 32 and g.name == "ring_room" and g.source == "ai2thor" and g.spec is None
    assert g.observations.shape == (N, 84, 84, 3) and g.observations.dtype == np.uint8
    assert g.distances.dtype == np.int16 and g.transitions.shape == (N, 3)
    # cells start at 0; every cell of the ring appears with all four headings
    assert sorted(set(map(tuple, g.cells.tolist()))) == sorted(RING)
    np.testing.assert_array_equal(g.headings, (data["rotation"] / 90).astype(int))
    np.testing.assert_array_equal(g.goal_candidates, np.arange(N))
    # our [MoveForward, RotateLeft, RotateRight] = their columns [0, 2, 1]; blocked = stay
    for s in range(N):
        fwd = data["graph"][s, 0]
        assert g.transitions[s, MOVE_FORWARD] == (s if fwd < 0 else fwd)
        assert g.transitions[s, ROTATE_LEFT] == data["graph"][s, 2]
        assert g.transitions[s, ROTATE_RIGHT] == data["graph"][s, 1]
        # and they mean what they mean on generated scenes: left = heading - 1, forward along the heading
        assert g.headings[g.transitions[s, ROTATE_LEFT]] == (g.headings[s] - 1) % 4
        assert g.headings[g.transitions[s, ROTATE_RIGHT]] == (g.headings[s] + 1) % 4
        if fwd >= 0:
            np.testing.assert_array_equal(g.cells[fwd], g.cells[s] + HEADING_VECTORS[g.headings[s]])
    # state_of finds a pose; the ring is one component, so every distance is finite
    assert g.state_of(g.cells[5], g.headings[5]) == 5
    assert (g.distances >= 0).all()
    np.testing.assert_array_equal(g.dump_distances, data["shortest_path_distance"])


def test_observations_area_resized(tmp_path):
    data = make_dump(RING, H=168, W=168)
    # 2x2 blocks average exactly; one state is a flat colour
    data["observation"][0] = np.array([10, 200, 30], np.uint8)
    path = write(tmp_path / "r.h5", data)
    g = load_ai2thor_dump(path)
    expect = data["observation"].astype(float).reshape(-1, 84, 2, 84, 2, 3).mean((2, 4))
    assert np.abs(g.observations.astype(float) - expect).max() <= 0.5 + 1e-6
    assert (g.observations[0] == [10, 200, 30]).all()


def test_dump_sized_views(tmp_path):
    """The published dumps' 300x400 frames: the 4:3 view is squeezed into 84x84."""
    data = make_dump(RING[:2], H=300, W=400)
    data["observation"][:, :, :200] = 0  # left half black, right half white
    data["observation"][:, :, 200:] = 255
    g = load_ai2thor_dump(write(tmp_path / "big.h5", data))
    assert g.observations.shape[1:] == (84, 84, 3)
    assert (g.observations[:, :, :42] == 0).all() and (g.observations[:, :, 42:] == 255).all()


@pytest.mark.parametrize("mark", [-1, 1000])
def test_unreachable_read_from_minus_one_and_1000(tmp_path, mark):
    cells = RING + [(6, 6)]  # a cell of its own: its four states see only each other
    data = make_dump(cells)
    data["shortest_path_distance"][data["shortest_path_distance"] < 0] = mark
    g = load_ai2thor_dump(write(tmp_path / "split.h5", data))
    island = np.flatnonzero((g.cells[:, 0] == g.cells[:, 0].max()) & (g.cells[:, 1] == g.cells[:, 1].max()))
    assert len(island) == 4
    rest = np.setdiff1d(np.arange(g.num_states), island)
    assert (g.dump_distances[np.ix_(island, rest)] == UNREACHABLE).all()
    assert (g.dump_distances[np.ix_(rest, island)] == UNREACHABLE).all()
    assert (g.distances[np.ix_(island, rest)] == UNREACHABLE).all()
    assert (g.distances[np.ix_(rest, rest)] >= 0).all()
    # batched starts are drawn only where the goal can be reached from
    env = BatchedNavigation(g, [int(rest[0])], num_envs=64, seed=0)
    assert np.isin(env.state, rest).all()
    env = BatchedNavigation(g, [int(island[0])], num_envs=64, seed=0)
    assert np.isin(env.state, island[1:]).all()


def test_goal_candidates_argument(ring_dump):
    path, _ = ring_dump
    g = load_ai2thor_dump(path, name="thor", goal_candidates=[3, 1, 3, 7])
    assert g.name == "thor"
    np.testing.assert_array_equal(g.goal_candidates, [1, 3, 7])
    with pytest.raises(ValueError, match="goal_candidates"):
        load_ai2thor_dump(path, goal_candidates=[0, 99])


def test_env_runs_on_imported_scene(ring_dump):
    path, _ = ring_dump
    g = load_ai2thor_dump(path)
    env = NavigationEnv(scene=g, num_goals=3, goal_seed=1)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (84, 84, 3) and info["distance"] == g.distances[info["state"], info["goal"]]
    total = 0.0
    for a in g.shortest_path(info["state"], info["goal"]):
        obs, r, term, trunc, info = env.step(a)
        total += r
    assert term and total == 1.0 and info["state"] == info["goal"]
    batched = BatchedNavigation(g, env.goals, num_envs=8, seed=0)
    for _ in range(50):
        batched.step(np.random.default_rng(0).integers(0, 3, 8))
    assert batched.observation().shape == (8, 84, 84, 3)
    stats = evaluate_episodes(g, ShortestPathPolicy(g), env.goals, episodes_per_goal=5)
    assert stats.success.all() and stats.spl == 1.0


# ------------------------------------------------------------------------- bad files

def _drop(key):
    return lambda d: d.pop(key)


def _set(key, value_of):
    return lambda d: d.__setitem__(key, value_of(d))


def _poke(key, index, value):
    def f(d):
        d[key] = d[key].copy()
        d[key][index] = value
    return f


BAD = {
    "missing observation": (_drop("observation"), "observation"),
    "missing graph": (_drop("graph"), "graph"),
    "missing location": (_drop("location"), "location"),
    "missing rotation": (_drop("rotation"), "rotation"),
    "missing distances": (_drop("shortest_path_distance"), "shortest_path_distance"),
    "observation ndim": (_set("observation", lambda d: d["observation"][..., 0]), "observation"),
    "observation channels": (_set("observation", lambda d: d["observation"][..., :2]), "observation"),
    "observation dtype": (_set("observation", lambda d: d["observation"].astype(np.float32)), "uint8"),
    "location shape": (_set("location", lambda d: np.zeros((len(d["graph"]), 3))), "location"),
    "rotation N mismatch": (_set("rotation", lambda d: d["rotation"][:-1]), "rotation"),
    "graph N mismatch": (_set("graph", lambda d: d["graph"][:-2]), "graph"),
    "graph columns": (_set("graph", lambda d: d["graph"][:, :3]), "graph"),
    "resnet N mismatch": (_set("resnet_feature", lambda d: d["resnet_feature"][:5]), "resnet_feature"),
    "graph to state N": (_poke("graph", (4, 0), 32), "does not exist"),
    "graph to state -2": (_poke("graph", (4, 1), -2), "does not exist"),
    "graph non-integer": (_set("graph", lambda d: d["graph"] + 0.5), "non-integer"),
    "distances non-square": (_set("shortest_path_distance", lambda d: d["shortest_path_distance"][:, :-1]), "square"),
    "distances N mismatch": (_set("shortest_path_distance", lambda d: d["shortest_path_distance"][:-1, :-1]),
                             "shortest_path_distance"),
    "distances negative": (_poke("shortest_path_distance", (0, 3), -5), "shortest_path_distance"),
    "rotation 45": (_poke("rotation", 7, 45.0), "multiple of 90"),
    "rotation NaN": (_poke("rotation", 7, np.nan), "NaN"),
    "location off grid": (_poke("location", (3, 0), 0.1), "grid"),
    "two states one pose": (_set("rotation", lambda d: np.where(d["rotation"] == 90, 0.0, d["rotation"])), "pose"),
}


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_bad_dump_names_file_and_problem(tmp_path, case):
    mutate, words = BAD[case]
    data = make_dump(RING)
    mutate(data)
    path = write(tmp_path / "bad_dump.h5", data)
    with pytest.raises(ValueError) as err:
        load_ai2thor_dump(path)
    msg = str(err.value)
    assert str(path) in msg and words in msg, msg


def test_group_instead_of_dataset(tmp_path):
    data = make_dump(RING)
    del data["graph"]
    path = write(tmp_path / "grp.h5", data)
    with h5py.File(path, "a") as f:
        f.create_group("graph")
    with pytest.raises(ValueError, match="'graph' is a group"):
        load_ai2thor_dump(path)


def test_not_hdf5_and_missing_file(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("this is not a scene dump\n")
    with pytest.raises(ValueError, match=f"{text}.*not an HDF5 file"):
        load_ai2thor_dump(text)
    with pytest.raises(FileNotFoundError, match="nowhere.h5"):
        load_ai2thor_dump(tmp_path / "nowhere.h5")


def test_goal_no_state_leads_to(tmp_path):
    data = make_dump(RING)
    data["graph"][data["graph"] == 5] = -1  # every way into state 5 is blocked
    g = load_ai2thor_dump(write(tmp_path / "oneway.h5", data))
    assert (g.distances[:, 5] < 0).sum() == g.num_states - 1
    for make in (lambda: NavigationEnv(scene=g, goals=[5]), lambda: BatchedNavigation(g, [5, 6], 4),
                 lambda: NavigationEnv(scene=g, goals=[6]).reset(options={"goal": 5})):
        with pytest.raises(ValueError, match=r"goal\(s\) \[5\] cannot be reached from any other state"):
            make()


def _damage(path, offset, n=16):
    b = bytearray(path.read_bytes())
    b[offset:offset + n] = b"\xff" * n
    path.write_bytes(bytes(b))


def test_damaged_object_header_names_file_and_dataset(tmp_path):
    path = write(tmp_path / "damaged_header.h5", make_dump(RING))
    with h5py.File(path, "r") as f:
        header = h5py.h5o.get_info(f["graph"].id).addr  # where the dataset's object header starts
    _damage(path, header)
    with pytest.raises(ValueError) as err:
        load_ai2thor_dump(path)
    msg = str(err.value)
    assert str(path) in msg and "'graph'" in msg and "damaged" in msg, msg


def test_damaged_data_chunk_names_file_and_dataset(tmp_path):
    data = make_dump(RING)
    path = tmp_path / "damaged_chunk.h5"
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            f.create_dataset(k, data=v, **({"compression": "gzip", "chunks": v.shape} if k == "observation" else {}))
    with h5py.File(path, "r") as f:
        chunk = f["observation"].id.get_chunk_info(0).byte_offset
    _damage(path, chunk + 8, 64)
    with pytest.raises(ValueError) as err:
        load_ai2thor_dump(path)
    msg = str(err.value)
    assert str(path) in msg and "'observation'" in msg and "damaged" in msg, msg
