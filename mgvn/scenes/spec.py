"""Procedural indoor rooms: the description that the renderer and meshcat both draw.

A room is a rectangle of ``width x depth`` grid cells of 0.5 m (Sec. V: the move's step length), walled
on all four sides, holding furniture that blocks the cells it stands on, and
decor (doors, windows, pictures) hung on the walls. Everything visible is an
axis-aligned box, so the same list of boxes feeds the numpy ray caster
(:mod:`mgvn.scenes.render`) and the 3D viewer (:mod:`mgvn.viz.meshcat_scene`).

Coordinates: metres, x east, y north, z up; cell ``(i, j)`` spans
``[i*0.5, (i+1)*0.5] x [j*0.5, (j+1)*0.5]``. Headings count clockwise seen from
above, as AI2-THOR's rotation does: 0 = north (+y), 1 = east, 2 = south, 3 = west.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Sequence

import numpy as np

CELL = 0.5  # metres per grid cell (paper Sec. V: "constant step length (0.5 m)")
WALL_HEIGHT = 2.6
EYE_HEIGHT = 1.25
HEADING_VECTORS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)], dtype=np.int64)  # (di, dj)

CATEGORIES = ("Bathroom", "Bedroom", "LivingRoom", "Kitchen")
# States in the AI2-THOR scenes as Zhu et al. (2017) dumped them (the paper's Sec. V); a generated room has
# free cells x 4 headings within a few per cent of these.
TARGET_STATES = {"Bathroom": 180, "Bedroom": 408, "LivingRoom": 468, "Kitchen": 676}


@dataclasses.dataclass(frozen=True)
class Box:
    """One axis-aligned box of the scene.

    ``lo``/``hi`` are corners in metres; ``kind`` is one of ``wall``, ``furniture``,
    ``door``, ``window``, ``picture``; ``pattern`` names the texture the renderer
    paints (see :func:`mgvn.scenes.render.shade`); ``seed`` varies it.
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    color: tuple[float, float, float]
    kind: str
    name: str
    pattern: str = "plain"
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class Furniture:
    """A piece of furniture: the cells it blocks and the boxes that draw it."""

    name: str
    cells: tuple[tuple[int, int], ...]
    boxes: tuple[Box, ...]


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Everything that defines a room; rendering it is a pure function of this."""

    category: str
    seed: int
    width: int  # cells along x
    depth: int  # cells along y
    floor_pattern: str
    floor_color: tuple[float, float, float]
    ceiling_color: tuple[float, float, float]
    walls: tuple[Box, ...]
    decor: tuple[Box, ...]
    furniture: tuple[Furniture, ...]

    @property
    def name(self) -> str:
        return f"{self.category}-{self.seed}"

    @property
    def boxes(self) -> tuple[Box, ...]:
        """All boxes: walls, decor, then every furniture part."""
        return self.walls + self.decor + tuple(b for f in self.furniture for b in f.boxes)

    @property
    def blocked(self) -> np.ndarray:
        """``(width, depth)`` bool: cells the agent cannot stand on."""
        grid = np.zeros((self.width, self.depth), dtype=bool)
        for f in self.furniture:
            for i, j in f.cells:
                grid[i, j] = True
        return grid

    @property
    def free_cells(self) -> np.ndarray:
        """``(C, 2)`` int: free cells in row-major order of ``(i, j)``."""
        return np.argwhere(~self.blocked)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    def digest(self) -> str:
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------
# Furniture catalogue: each maker returns boxes for a footprint of (w, d) cells at
# cell (i, j) whose "front" faces ``facing`` (a heading); rotation swaps w and d.

Rgb = tuple[float, float, float]


def _jitter(rng: np.random.Generator, color: Sequence[float], amount: float = 0.08) -> Rgb:
    c = np.clip(np.asarray(color) + rng.uniform(-amount, amount, 3), 0.02, 0.98)
    return tuple(float(round(x, 3)) for x in c)


def _box(lo, hi, color, name, kind="furniture", pattern="plain", seed=0) -> Box:
    return Box(tuple(float(round(v, 4)) for v in lo), tuple(float(round(v, 4)) for v in hi),
               color, kind, name, pattern, int(seed))


def _parts(rng, kind: str, x0: float, y0: float, x1: float, y1: float, facing: int) -> list[Box]:
    """Boxes drawing one furniture ``kind`` inside the footprint rectangle.

    ``facing`` is the heading the front of the piece looks towards (used for
    backs of chairs and sofas, headboards, screens).
    """
    m = 0.04  # margin inside the footprint, so neighbours do not fuse
    x0, y0, x1, y1 = x0 + m, y0 + m, x1 - m, y1 - m
    s = int(rng.integers(1 << 30))

    def back_strip(thick: float):
        # the strip of the footprint on the side opposite to ``facing``
        if facing == 0:
            return x0, y0, x1, y0 + thick
        if facing == 2:
            return x0, y1 - thick, x1, y1
        if facing == 1:
            return x0, y0, x0 + thick, y1
        return x1 - thick, y0, x1, y1

    def legs(top_z, color, name, r=0.05):
        out = []
        for lx, ly in ((x0, y0), (x1 - r, y0), (x0, y1 - r), (x1 - r, y1 - r)):
            out.append(_box((lx, ly, 0), (lx + r, ly + r, top_z), color, name))
        return out

    wood = _jitter(rng, rng.choice([(0.55, 0.36, 0.2), (0.7, 0.52, 0.32), (0.35, 0.22, 0.14), (0.82, 0.72, 0.55)]))
    fabric = _jitter(rng, rng.choice([(0.25, 0.35, 0.6), (0.6, 0.2, 0.2), (0.3, 0.5, 0.35), (0.55, 0.55, 0.58), (0.75, 0.6, 0.3)]))
    white = _jitter(rng, (0.9, 0.9, 0.88), 0.04)
    metal = _jitter(rng, (0.65, 0.67, 0.7), 0.05)
    if kind == "bed":
        bx = back_strip(0.12)
        return [_box((x0, y0, 0), (x1, y1, 0.45), wood, "bed frame", pattern="wood", seed=s),
                _box((x0 + 0.05, y0 + 0.05, 0.45), (x1 - 0.05, y1 - 0.05, 0.6), fabric, "duvet", pattern="fabric", seed=s),
                _box((bx[0], bx[1], 0), (bx[2], bx[3], 1.05), wood, "headboard", pattern="wood", seed=s)]
    if kind in ("wardrobe", "bookshelf", "fridge", "shelf", "cabinet_tall"):
        h = {"wardrobe": 2.05, "bookshelf": 1.9, "fridge": 1.85, "shelf": 1.6, "cabinet_tall": 2.0}[kind]
        color = metal if kind == "fridge" else wood
        pattern = {"bookshelf": "books", "fridge": "panels", "wardrobe": "panels"}.get(kind, "wood")
        return [_box((x0, y0, 0), (x1, y1, h), color, kind, pattern=pattern, seed=s)]
    if kind in ("table", "desk", "dining_table", "coffee_table", "side_table"):
        h = {"table": 0.75, "desk": 0.75, "dining_table": 0.76, "coffee_table": 0.42, "side_table": 0.55}[kind]
        top = _box((x0, y0, h - 0.05), (x1, y1, h), wood, kind + " top", pattern="wood", seed=s)
        parts = [top] + legs(h - 0.05, wood, kind + " leg")
        if kind in ("desk", "dining_table"):
            # something on the table so the view of it is discriminative
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            parts.append(_box((cx - 0.12, cy - 0.1, h), (cx + 0.12, cy + 0.1, h + 0.25),
                              _jitter(rng, (0.8, 0.75, 0.2), 0.2), "vase" if kind == "dining_table" else "lamp"))
        return parts
    if kind == "chair":
        bx = back_strip(0.08)
        return [_box((x0 + 0.05, y0 + 0.05, 0.42), (x1 - 0.05, y1 - 0.05, 0.47), wood, "chair seat", pattern="wood", seed=s),
                *legs(0.42, wood, "chair leg", 0.04),
                _box((bx[0], bx[1], 0.47), (bx[2], bx[3], 0.95), wood, "chair back", pattern="wood", seed=s)]
    if kind in ("sofa", "armchair"):
        bx = back_strip(0.2)
        return [_box((x0, y0, 0), (x1, y1, 0.42), fabric, kind + " seat", pattern="fabric", seed=s),
                _box((bx[0], bx[1], 0.42), (bx[2], bx[3], 0.85), fabric, kind + " back", pattern="fabric", seed=s)]
    if kind in ("counter", "sink_cabinet", "stove", "tv_stand", "dresser", "nightstand"):
        h = {"counter": 0.9, "sink_cabinet": 0.85, "stove": 0.9, "tv_stand": 0.55, "dresser": 1.0, "nightstand": 0.55}[kind]
        body = white if kind in ("counter", "sink_cabinet", "stove") else wood
        parts = [_box((x0, y0, 0), (x1, y1, h), body, kind, pattern="drawers", seed=s)]
        if kind in ("counter", "sink_cabinet"):
            parts.append(_box((x0 - 0.02, y0 - 0.02, h), (x1 + 0.02, y1 + 0.02, h + 0.04),
                              _jitter(rng, (0.25, 0.25, 0.28), 0.1), kind + " worktop", pattern="granite", seed=s))
        if kind == "stove":
            parts.append(_box((x0 + 0.05, y0 + 0.05, h), (x1 - 0.05, y1 - 0.05, h + 0.03), (0.08, 0.08, 0.08), "hob"))
        if kind == "tv_stand":
            bx = back_strip(0.06)
            parts.append(_box((bx[0], bx[1], h + 0.05), (bx[2], bx[3], h + 0.65), (0.05, 0.05, 0.07), "tv", pattern="screen", seed=s))
        if kind == "nightstand":
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            parts.append(_box((cx - 0.08, cy - 0.08, h), (cx + 0.08, cy + 0.08, h + 0.4), _jitter(rng, (0.95, 0.85, 0.5)), "lamp"))
        return parts
    if kind == "island":
        return [_box((x0, y0, 0), (x1, y1, 0.9), wood, "island", pattern="drawers", seed=s),
                _box((x0 - 0.03, y0 - 0.03, 0.9), (x1 + 0.03, y1 + 0.03, 0.94), _jitter(rng, (0.85, 0.85, 0.82), 0.05),
                     "island top", pattern="granite", seed=s)]
    if kind == "toilet":
        bx = back_strip(0.18)
        return [_box((x0 + 0.08, y0 + 0.08, 0), (x1 - 0.08, y1 - 0.08, 0.42), white, "toilet bowl"),
                _box((bx[0], bx[1], 0), (bx[2], bx[3], 0.8), white, "cistern")]
    if kind == "bathtub":
        return [_box((x0, y0, 0), (x1, y1, 0.55), white, "bathtub", pattern="tiles", seed=s),
                _box((x0 + 0.08, y0 + 0.08, 0.5), (x1 - 0.08, y1 - 0.08, 0.56), _jitter(rng, (0.6, 0.8, 0.9), 0.05), "water")]
    if kind == "plant":
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        return [_box((cx - 0.13, cy - 0.13, 0), (cx + 0.13, cy + 0.13, 0.35), _jitter(rng, (0.6, 0.3, 0.2)), "pot"),
                _box((cx - 0.2, cy - 0.2, 0.35), (cx + 0.2, cy + 0.2, 1.15), _jitter(rng, (0.2, 0.55, 0.2), 0.1),
                     "plant", pattern="leaves", seed=s)]
    if kind in ("basket", "bin", "washing_machine", "lamp_floor"):
        h = {"basket": 0.5, "bin": 0.6, "washing_machine": 0.85, "lamp_floor": 1.6}[kind]
        if kind == "lamp_floor":
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            return [_box((cx - 0.03, cy - 0.03, 0), (cx + 0.03, cy + 0.03, 1.3), metal, "lamp pole"),
                    _box((cx - 0.18, cy - 0.18, 1.3), (cx + 0.18, cy + 0.18, 1.6), _jitter(rng, (0.95, 0.9, 0.7)), "lamp shade")]
        color = white if kind == "washing_machine" else _jitter(rng, rng.choice([(0.8, 0.7, 0.4), (0.3, 0.3, 0.35), (0.2, 0.5, 0.7)]))
        return [_box((x0 + 0.06, y0 + 0.06, 0), (x1 - 0.06, y1 - 0.06, h), color, kind,
                     pattern="panels" if kind == "washing_machine" else "plain", seed=s)]
    raise ValueError(f"unknown furniture kind {kind!r}")


# (kind, w, d, against_wall, count range). Big pieces first; fillers are the 1x1 pieces
# added or left out until the free-cell count meets the category's target.
CATALOGUE = {
    "Bathroom": dict(main=[("bathtub", 3, 2, True, (1, 1)), ("toilet", 1, 1, True, (1, 1)),
                           ("sink_cabinet", 2, 1, True, (1, 1)), ("shelf", 1, 1, True, (1, 1))],
                     fillers=["basket", "washing_machine", "plant", "bin"],
                     floors=[("tiles", (0.85, 0.85, 0.82)), ("tiles", (0.6, 0.7, 0.75))]),
    "Bedroom": dict(main=[("bed", 4, 3, True, (1, 1)), ("wardrobe", 3, 1, True, (1, 1)),
                          ("nightstand", 1, 1, True, (1, 2)), ("desk", 3, 2, True, (1, 1)),
                          ("chair", 1, 1, False, (1, 1)), ("dresser", 2, 1, True, (1, 1))],
                    fillers=["plant", "lamp_floor", "basket", "bookshelf"],
                    floors=[("wood", (0.62, 0.45, 0.3)), ("carpet", (0.55, 0.5, 0.45))]),
    "LivingRoom": dict(main=[("sofa", 4, 2, True, (1, 1)), ("armchair", 2, 2, False, (1, 2)),
                             ("coffee_table", 2, 2, False, (1, 1)), ("tv_stand", 3, 1, True, (1, 1)),
                             ("bookshelf", 2, 1, True, (1, 2)), ("side_table", 1, 1, False, (1, 2))],
                       fillers=["plant", "lamp_floor", "side_table", "basket"],
                       floors=[("wood", (0.7, 0.55, 0.38)), ("carpet", (0.45, 0.4, 0.5))]),
    "Kitchen": dict(main=[("counter", 4, 1, True, (2, 3)), ("fridge", 2, 1, True, (1, 1)),
                          ("stove", 1, 1, True, (1, 1)), ("island", 3, 2, False, (1, 1)),
                          ("dining_table", 3, 2, False, (1, 1)), ("chair", 1, 1, False, (2, 4)),
                          ("cabinet_tall", 2, 1, True, (1, 1))],
                    fillers=["bin", "plant", "chair", "counter"],
                    floors=[("tiles", (0.8, 0.78, 0.7)), ("tiles", (0.5, 0.5, 0.55)), ("wood", (0.6, 0.45, 0.3))]),
}
WALL_PATTERNS = ("plain", "stripes", "tiles", "brick", "dots")
WALL_COLORS = [(0.88, 0.85, 0.78), (0.75, 0.82, 0.88), (0.85, 0.78, 0.7), (0.78, 0.85, 0.76),
               (0.9, 0.9, 0.9), (0.82, 0.74, 0.8), (0.7, 0.66, 0.6)]


def _connected(free: np.ndarray) -> bool:
    """Whether the free cells of a ``(W, D)`` grid form one 4-connected component."""
    cells = np.argwhere(free)
    if len(cells) == 0:
        return False
    seen = np.zeros_like(free)
    stack = [tuple(cells[0])]
    seen[stack[0]] = True
    count = 1
    W, D = free.shape
    while stack:
        i, j = stack.pop()
        for di, dj in HEADING_VECTORS:
            a, b = i + di, j + dj
            if 0 <= a < W and 0 <= b < D and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                count += 1
                stack.append((a, b))
    return count == len(cells)


def _place(rng, blocked, keep_free, w, d, against_wall):
    """Find a footprint for a ``w x d`` piece; return (i, j, w, d, facing) or None."""
    W, D = blocked.shape
    for _ in range(200):
        if against_wall:
            wall = int(rng.integers(4))  # which wall the back touches: 0 south, 1 west, 2 north, 3 east
            ww, dd = (w, d) if wall in (0, 2) else (d, w)
            if ww > W or dd > D:
                continue
            if wall == 0:
                i, j, facing = int(rng.integers(0, W - ww + 1)), 0, 0
            elif wall == 2:
                i, j, facing = int(rng.integers(0, W - ww + 1)), D - dd, 2
            elif wall == 1:
                i, j, facing = 0, int(rng.integers(0, D - dd + 1)), 1
            else:
                i, j, facing = W - ww, int(rng.integers(0, D - dd + 1)), 3
        else:
            ww, dd = (w, d) if rng.random() < 0.5 else (d, w)
            if ww > W - 2 or dd > D - 2:
                continue
            i, j = int(rng.integers(1, W - ww)), int(rng.integers(1, D - dd))
            facing = int(rng.integers(4))
        region = (slice(i, i + ww), slice(j, j + dd))
        if blocked[region].any() or keep_free[region].any():
            continue
        trial = blocked.copy()
        trial[region] = True
        if not _connected(~trial):
            continue
        return i, j, ww, dd, facing
    return None


def _wall_boxes(rng, W, D) -> list[Box]:
    """The four walls, each its own colour and pattern."""
    Wm, Dm, t, H = W * CELL, D * CELL, 0.1, WALL_HEIGHT
    sides = [((0 - t, -t, 0), (Wm + t, 0, H)),        # south wall, faces north
             ((-t, 0, 0), (0, Dm, H)),                # west wall
             ((0 - t, Dm, 0), (Wm + t, Dm + t, H)),   # north wall
             ((Wm, 0, 0), (Wm + t, Dm, H))]           # east wall
    base = rng.choice(len(WALL_COLORS))
    walls = []
    for k, (lo, hi) in enumerate(sides):
        # neighbouring walls differ, so the heading is visible from the wall colour alone
        color = _jitter(rng, WALL_COLORS[(base + k * 2) % len(WALL_COLORS)], 0.03)
        pattern = WALL_PATTERNS[int(rng.integers(len(WALL_PATTERNS)))]
        walls.append(_box(lo, hi, color, f"wall {'SWNE'[k]}", kind="wall", pattern=pattern, seed=int(rng.integers(1 << 30))))
    return walls


def _decor(rng, W, D) -> tuple[list[Box], np.ndarray]:
    """Doors, windows and pictures on the walls; the cells that must stay free."""
    Wm, Dm = W * CELL, D * CELL
    keep_free = np.zeros((W, D), dtype=bool)
    boxes: list[Box] = []
    used: dict[int, list[tuple[float, float]]] = {k: [] for k in range(4)}

    def spot(wall, width):
        length = Wm if wall in (0, 2) else Dm
        for _ in range(50):
            a = float(rng.uniform(0.3, length - width - 0.3)) if length - width - 0.6 > 0 else None
            if a is None:
                return None
            if all(a + width + 0.2 < u or a > v + 0.2 for u, v in used[wall]):
                used[wall].append((a, a + width))
                return a
        return None

    def on_wall(wall, a, width, z0, z1, eps=0.025):
        if wall == 0:
            return (a, 0, z0), (a + width, eps, z1)
        if wall == 2:
            return (a, Dm - eps, z0), (a + width, Dm, z1)
        if wall == 1:
            return (0, a, z0), (eps, a + width, z1)
        return (Wm - eps, a, z0), (Wm, a + width, z1)

    door_wall = int(rng.integers(4))
    a = spot(door_wall, 0.9)
    if a is not None:
        lo, hi = on_wall(door_wall, a, 0.9, 0.0, 2.05)
        boxes.append(_box(lo, hi, _jitter(rng, (0.5, 0.33, 0.2)), "door", kind="door", pattern="door", seed=int(rng.integers(1 << 30))))
        # cells in front of the door stay free (one cannot block the way in)
        for c in range(int(a / CELL), int((a + 0.9) / CELL) + 1):
            if door_wall == 0 and c < W:
                keep_free[c, 0] = True
            elif door_wall == 2 and c < W:
                keep_free[c, D - 1] = True
            elif door_wall == 1 and c < D:
                keep_free[0, c] = True
            elif door_wall == 3 and c < D:
                keep_free[W - 1, c] = True
    for _ in range(int(rng.integers(1, 3))):
        wall = int(rng.integers(4))
        width = float(rng.uniform(0.8, 1.4))
        a = spot(wall, width)
        if a is not None:
            lo, hi = on_wall(wall, a, width, 0.9, 2.1)
            boxes.append(_box(lo, hi, (0.6, 0.78, 0.95), "window", kind="window", pattern="window", seed=int(rng.integers(1 << 30))))
    for _ in range(int(rng.integers(2, 5))):
        wall = int(rng.integers(4))
        width = float(rng.uniform(0.4, 0.9))
        a = spot(wall, width)
        if a is not None:
            z0 = float(rng.uniform(1.1, 1.5))
            lo, hi = on_wall(wall, a, width, z0, z0 + width * float(rng.uniform(0.6, 1.2)))
            boxes.append(_box(lo, hi, _jitter(rng, rng.uniform(0.2, 0.9, 3), 0.0), "picture", kind="picture",
                              pattern="picture", seed=int(rng.integers(1 << 30))))
    return boxes, keep_free


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"scene seed must be an integer, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"scene seed must be non-negative, got {seed}")
    return int(seed)


def generate_scene(category: str, seed: int) -> SceneSpec:
    """A room of ``category`` drawn from ``seed``; the same arguments give the same room.

    The number of states (free cells x 4 headings) lands within a few per cent of
    the AI2-THOR scene of that category (Zhu et al. 2017's dumps).
    """
    if category not in CATALOGUE:
        raise ValueError(f"unknown scene category {category!r}; choose one of {', '.join(CATEGORIES)}")
    seed = _check_seed(seed)
    cat = CATALOGUE[category]
    target_free = TARGET_STATES[category] // 4
    # a stable stream per (category, seed)
    base = int.from_bytes(hashlib.sha256(f"{category}:{seed}".encode()).digest()[:8], "little")
    for attempt in range(100):
        rng = np.random.default_rng([base, attempt])
        pieces = [(k, w, d, wall) for k, w, d, wall, (lo, hi) in cat["main"]
                  for _ in range(int(rng.integers(lo, hi + 1)))]
        footprint = sum(w * d for _, w, d, _ in pieces)
        area = target_free + footprint + int(rng.integers(0, 4))
        aspect = rng.uniform(1.0, 1.5)
        W = max(5, int(round(np.sqrt(area * aspect))))
        D = max(5, int(round(area / W)))
        if rng.random() < 0.5:
            W, D = D, W
        walls = _wall_boxes(rng, W, D)
        decor, keep_free = _decor(rng, W, D)
        blocked = np.zeros((W, D), dtype=bool)
        furniture: list[Furniture] = []

        def add(kind, w, d, wall):
            spot = _place(rng, blocked, keep_free, w, d, wall)
            if spot is None:
                return False
            i, j, ww, dd, facing = spot
            blocked[i:i + ww, j:j + dd] = True
            cells = tuple((a, b) for a in range(i, i + ww) for b in range(j, j + dd))
            boxes = _parts(rng, kind, i * CELL, j * CELL, (i + ww) * CELL, (j + dd) * CELL, facing)
            furniture.append(Furniture(kind, cells, tuple(boxes)))
            return True

        for kind, w, d, wall in pieces:
            add(kind, w, d, wall)
        # fill with 1x1 pieces until the free-cell count is at the target
        fails = 0
        while (~blocked).sum() > target_free and fails < 30:
            if not add(cat["fillers"][int(rng.integers(len(cat["fillers"])))], 1, 1, bool(rng.random() < 0.6)):
                fails += 1
        free = int((~blocked).sum())
        if abs(free - target_free) <= max(1, 0.03 * target_free) and _connected(~blocked):
            pattern, fcolor = cat["floors"][int(rng.integers(len(cat["floors"])))]
            return SceneSpec(category, seed, W, D, pattern, _jitter(rng, fcolor, 0.04),
                             _jitter(rng, (0.95, 0.95, 0.93), 0.02), tuple(walls), tuple(decor), tuple(furniture))
    raise RuntimeError(f"could not lay out a {category} room for seed {seed}")  # pragma: no cover


def small_room(width: int = 4, depth: int = 3, seed: int = 0) -> SceneSpec:
    """A bare room of ``width x depth`` cells with a door, windows and pictures, no furniture.

    Small enough (``4 * width * depth`` states) that an agent learns it in
    seconds: the tests' and exercises' tiny task. Build it with
    :func:`mgvn.scenes.graph.build_graph`.
    """
    _check_seed(seed)
    if width < 2 or depth < 2:
        raise ValueError(f"a room needs at least 2 x 2 cells, got {width} x {depth}")
    rng = np.random.default_rng([int(seed), width, depth, 7])
    walls = _wall_boxes(rng, width, depth)
    decor, _ = _decor(rng, width, depth)
    return SceneSpec("Small", int(seed), width, depth, "wood", _jitter(rng, (0.62, 0.45, 0.3), 0.04),
                     (0.95, 0.95, 0.93), tuple(walls), tuple(decor), ())
