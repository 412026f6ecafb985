"""The numpy ray caster: what a pose sees, image format, field of view."""

from __future__ import annotations

import numpy as np
import pytest

from mgvn.scenes import render_view
from mgvn.scenes.render import _FACE_LIGHT
from mgvn.scenes.spec import CELL, WALL_HEIGHT, Box, SceneSpec

# an empty 3x3 room whose walls are plain red (S), green (W), blue (N) and yellow (E)
WALL_RGB = {"S": (0.8, 0.1, 0.1), "W": (0.1, 0.7, 0.1), "N": (0.1, 0.2, 0.8), "E": (0.8, 0.8, 0.1)}


def empty_room(n: int = 3) -> SceneSpec:
    m, t, H = n * CELL, 0.1, WALL_HEIGHT
    walls = (Box((-t, -t, 0), (m + t, 0, H), WALL_RGB["S"], "wall", "wall S"),
             Box((-t, 0, 0), (0, m, H), WALL_RGB["W"], "wall", "wall W"),
             Box((-t, m, 0), (m + t, m + t, H), WALL_RGB["N"], "wall", "wall N"),
             Box((m, 0, 0), (m + t, m, H), WALL_RGB["E"], "wall", "wall E"))
    return SceneSpec("Bathroom", 0, n, n, "plain", (0.5, 0.5, 0.5), (0.95, 0.95, 0.95), walls, (), ())


def centre(img: np.ndarray, half: int = 10) -> np.ndarray:
    c = img.shape[0] // 2
    return img[c - half:c + half, c - half:c + half].reshape(-1, 3).astype(float)


# heading -> (wall it faces, face-light index of that wall's face: x-normal 0, y-normal 1)
FACING = {0: ("N", 1), 1: ("E", 0), 2: ("S", 1), 3: ("W", 0)}
ADJACENT = {0: (1, 2), 1: (2, 1), 2: (1, 0), 3: (0, 1)}  # a cell next to that wall


@pytest.mark.parametrize("heading", range(4))
def test_facing_a_wall_close_fills_the_centre_with_its_colour(heading):
    spec = empty_room()
    wall, axis = FACING[heading]
    img = render_view(spec, ADJACENT[heading], heading)
    # plain texture: colour x (0.95..1.03 noise) x face light x distance fall-off at 0.25 m
    expect = np.array(WALL_RGB[wall]) * _FACE_LIGHT[axis] / (1 + 0.035 * 0.25) * 255
    px = centre(img)
    assert np.all(np.abs(px - expect) <= 0.06 * expect + 2), (px.mean(0), expect)
    # facing away, the centre shows the opposite wall, in its own colour
    away = render_view(spec, ADJACENT[heading], (heading + 2) % 4)
    opposite = FACING[(heading + 2) % 4][0]
    assert np.abs(centre(away).mean(0) - px.mean(0)).max() > 60
    assert np.argmax(centre(away).mean(0)) == np.argmax(WALL_RGB[opposite])


def test_generated_room_wall_fills_centre(bathroom):
    """In a generated room, from every free cell beside a wall, facing it, the centre is that wall (or decor on it)."""
    spec = bathroom.spec
    walls = {0: 2, 1: 3, 2: 0, 3: 1}  # heading -> index of the wall it faces (S, W, N, E order)
    n_wall = len(spec.walls) + len(spec.decor)
    checked = 0
    for s in range(0, bathroom.num_states):
        (i, j), h = bathroom.cells[s], int(bathroom.headings[s])
        beside = {0: j == spec.depth - 1, 1: i == spec.width - 1, 2: j == 0, 3: i == 0}[h]
        if not beside:
            continue
        _, ids = render_view(spec, (i, j), h, return_ids=True)
        c = ids.shape[0] // 2
        mid = ids[c - 16:c + 16, c - 16:c + 16]
        assert ((mid == walls[h]) | ((mid >= len(spec.walls)) & (mid < n_wall))).all(), (s, np.unique(mid))
        checked += 1
        if checked >= 12:
            break
    assert checked == 12


def test_image_format_and_determinism(bathroom):
    spec = bathroom.spec
    cell = tuple(bathroom.cells[0])
    img = render_view(spec, cell, 0)
    assert img.shape == (84, 84, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, render_view(spec, cell, 0))
    np.testing.assert_array_equal(img, bathroom.observations[0])  # the graph stores exactly this view
    small, ids = render_view(spec, cell, 0, size=32, supersample=3, return_ids=True)
    assert small.shape == (32, 32, 3) and ids.shape == (96, 96)
    assert img.std() > 5  # not a flat image


def test_field_of_view():
    """From the centre of a 3x3 room facing north, the north wall is 0.75 m ahead and the side walls
    0.75 m aside: a 90-degree view just spans the north wall, a wider one also sees the side walls
    and the floor."""
    spec = empty_room()
    north, west, east = 2, 1, 3
    for fov, expect_sides in ((60.0, False), (90.0, False), (120.0, True)):
        _, ids = render_view(spec, (1, 1), 0, size=42, supersample=1, fov_deg=fov, return_ids=True)
        row, col = ids[21], ids[:, 21]
        sides = np.isin(row, [west, east])
        if expect_sides:
            assert sides[:5].all() and (row[:5] == west).all() and (row[-5:] == east).all()
            assert col[-1] == -1 and col[0] == north  # the floor below (eye 1.25 m, wall 2.6 m high)
        else:
            assert (row == north).all() and (col == north).all()
