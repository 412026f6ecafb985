"""Procedural rooms: sizes like the AI2-THOR scenes, many distinct rooms, determinism, errors."""

from __future__ import annotations

import numpy as np
import pytest

from mgvn.scenes import CATEGORIES, TARGET_STATES, generate_scene, load_scene
from mgvn.scenes.spec import CELL, HEADING_VECTORS

SEEDS = range(20)  # 16 training + 4 test rooms, as the generalisation chapter needs


def bfs_cells(free: np.ndarray) -> int:
    """Number of free cells 4-connected to the first free one, in plain Python."""
    cells = {tuple(c) for c in np.argwhere(free)}
    start = min(cells)
    seen, todo = {start}, [start]
    while todo:
        i, j = todo.pop()
        for di, dj in HEADING_VECTORS.tolist():
            n = (i + di, j + dj)
            if n in cells and n not in seen:
                seen.add(n)
                todo.append(n)
    return len(seen)


@pytest.fixture(scope="module")
def specs():
    return {c: [generate_scene(c, s) for s in SEEDS] for c in CATEGORIES}


@pytest.mark.parametrize("category", CATEGORIES)
def test_sizes_near_ai2thor(specs, category):
    target = TARGET_STATES[category]
    for spec in specs[category]:
        states = 4 * len(spec.free_cells)
        assert abs(states - target) <= 0.15 * target, (spec.name, states, target)


@pytest.mark.parametrize("category", CATEGORIES)
def test_twenty_distinct_connected_rooms(specs, category):
    rooms = specs[category]
    assert len({s.digest() for s in rooms}) == len(rooms)
    # distinct as rooms, not only as descriptions: the free-cell layouts differ
    layouts = {(s.width, s.depth, s.blocked.tobytes()) for s in rooms}
    assert len(layouts) == len(rooms)
    for s in rooms:
        free = ~s.blocked
        assert bfs_cells(free) == free.sum(), f"{s.name}: free cells are not one connected area"


@pytest.mark.parametrize("category", CATEGORIES)
def test_room_contents(specs, category):
    """Four walls, a door, decor, and furniture of several kinds, heights and colours that block cells."""
    for s in specs[category][:5]:
        assert [b.kind for b in s.walls] == ["wall"] * 4
        assert len({b.color for b in s.walls}) == 4
        kinds = {b.kind for b in s.decor}
        assert "door" in kinds and kinds & {"window", "picture"}
        assert len({f.name for f in s.furniture}) >= 3
        tops = {round(max(b.hi[2] for b in f.boxes), 2) for f in s.furniture}
        assert len(tops) >= 3
        assert len({b.color for f in s.furniture for b in f.boxes}) >= 4
        blocked = s.blocked
        for f in s.furniture:
            for i, j in f.cells:
                assert 0 <= i < s.width and 0 <= j < s.depth and blocked[i, j]
            # a piece's boxes stand over its own cells
            lo = np.min([b.lo[:2] for b in f.boxes], 0)
            hi = np.max([b.hi[:2] for b in f.boxes], 0)
            cells = np.array(f.cells)
            assert (lo >= cells.min(0) * CELL - 0.05).all() and (hi <= (cells.max(0) + 1) * CELL + 0.05).all()


def test_deterministic():
    a, b = generate_scene("Kitchen", 7), generate_scene("Kitchen", 7)
    assert a == b and a.to_json() == b.to_json() and a.digest() == b.digest()
    assert a != generate_scene("Kitchen", 8)
    assert generate_scene("Bathroom", 3).digest() != generate_scene("Bedroom", 3).digest()


def test_numpy_integer_seed_is_the_same_room():
    assert generate_scene("Bathroom", np.int64(4)) == generate_scene("Bathroom", 4)


@pytest.mark.parametrize("fn", [generate_scene, load_scene])
def test_unknown_category(fn):
    with pytest.raises(ValueError) as err:
        fn("Garage", 0)
    msg = str(err.value)
    assert "'Garage'" in msg and all(c in msg for c in CATEGORIES)


@pytest.mark.parametrize("seed", [1.5, "3", None, True])
def test_seed_must_be_an_integer(seed):
    with pytest.raises(TypeError, match="seed must be an integer"):
        generate_scene("Bathroom", seed)


def test_seed_must_be_non_negative():
    with pytest.raises(ValueError, match="non-negative.*-1"):
        generate_scene("Bathroom", -1)
