"""The graph of views: a scene precomputed for table-lookup navigation.

A state is a pose, ``state = cell_index * 4 + heading``. Everything an agent or
an evaluator needs is a table indexed by state:

============================  ==============================  =====================================
field                         shape, dtype                    meaning
============================  ==============================  =====================================
``observations``              ``(N, 84, 84, 3) uint8``        first-person view of each state
``transitions``               ``(N, 3) int32``                next state per action (Move, Left, Right)
``distances``                 ``(N, N) int16``                fewest actions from row to column; -1 unreachable
``cells``, ``headings``       ``(N, 2) int``, ``(N,) int``    the pose of each state
``goal_candidates``           ``(K,) int64``                  states that may serve as goals
============================  ==============================  =====================================

Built graphs are cached on disk (``$MGVN_CACHE`` or ``~/.cache/mgvn``), keyed by
the scene spec and a digest of the world's source code, so a changed renderer
never serves a stale scene.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .render import VIEW_SIZE, render_view, view_content
from .spec import CATEGORIES, HEADING_VECTORS, SceneSpec, generate_scene

MOVE_FORWARD, ROTATE_LEFT, ROTATE_RIGHT = 0, 1, 2
ACTION_NAMES = ("MoveForward", "RotateLeft", "RotateRight")
UNREACHABLE = -1

# A goal view must show furniture or decor on at least this fraction of its pixels,
# from at least this many distinct objects (Sec. III-D: a white wall "has few discriminative features").
MIN_GOAL_CONTENT = 0.12
MIN_GOAL_OBJECTS = 2


@dataclasses.dataclass
class SceneGraph:
    """A scene as tables over its ``N`` states (see the module docstring)."""

    name: str
    observations: np.ndarray
    transitions: np.ndarray
    distances: np.ndarray
    cells: np.ndarray
    headings: np.ndarray
    goal_candidates: np.ndarray
    content: np.ndarray | None = None
    spec: SceneSpec | None = None
    source: str = "generated"

    @property
    def num_states(self) -> int:
        return len(self.transitions)

    @property
    def category(self) -> str:
        return self.spec.category if self.spec is not None else self.name.split("-")[0]

    @property
    def poses(self) -> np.ndarray:
        """``(N, 3) float``: x, y in metres (cell centres) and rotation in degrees (0 = north)."""
        from .spec import CELL

        xy = (self.cells + 0.5) * CELL
        return np.column_stack([xy, self.headings * 90.0])

    def state_of(self, cell, heading: int) -> int:
        """State id of a pose; raises ``ValueError`` if the cell is blocked or outside."""
        cell = tuple(int(c) for c in cell)
        match = np.flatnonzero((self.cells[:, 0] == cell[0]) & (self.cells[:, 1] == cell[1])
                               & (self.headings == int(heading) % 4))
        if len(match) == 0:
            raise ValueError(f"{self.name}: no free pose at cell {cell}, heading {heading}")
        return int(match[0])

    def shortest_path(self, start: int, goal: int) -> list[int]:
        """Actions of one shortest path from ``start`` to ``goal``."""
        d = self.distances[:, goal]
        if d[start] < 0:
            raise ValueError(f"{self.name}: goal {goal} is unreachable from state {start}")
        actions, s = [], int(start)
        while s != goal:
            a = int(np.argmin(np.where(d[self.transitions[s]] < 0, 1 << 15, d[self.transitions[s]])))
            actions.append(a)
            s = int(self.transitions[s, a])
        return actions

    def choose_goals(self, num_goals: int, seed: int = 0) -> np.ndarray:
        """``num_goals`` candidate states, spread over the room (seeded farthest-point choice)."""
        cands = self.goal_candidates
        if not 1 <= num_goals <= len(cands):
            raise ValueError(f"{self.name}: num_goals must be in [1, {len(cands)}] (goal candidates), got {num_goals}")
        rng = np.random.default_rng(seed)
        chosen = [int(rng.choice(cands))]
        sym = np.where(self.distances < 0, 10_000, self.distances).astype(np.int64)
        sym = sym + sym.T
        while len(chosen) < num_goals:
            gap = sym[np.ix_(cands, chosen)].min(1)
            gap[np.isin(cands, chosen)] = -1
            chosen.append(int(cands[int(np.argmax(gap))]))
        return np.array(chosen, dtype=np.int64)

    def validate(self, where: str = "") -> None:
        """Check the tables are consistent; raise ``ValueError`` naming the problem."""
        where = where or self.name
        N = self.num_states
        if self.observations.shape[0] != N or self.observations.ndim != 4 or self.observations.shape[-1] != 3:
            raise ValueError(f"{where}: observations have shape {self.observations.shape}, expected ({N}, H, W, 3)")
        if self.transitions.shape != (N, 3):
            raise ValueError(f"{where}: transitions have shape {self.transitions.shape}, expected ({N}, 3)")
        if self.transitions.min() < 0 or self.transitions.max() >= N:
            raise ValueError(f"{where}: a transition leads to a state outside [0, {N})")
        if self.distances.shape != (N, N):
            raise ValueError(f"{where}: distances have shape {self.distances.shape}, expected ({N}, {N})")
        if len(self.goal_candidates) and (self.goal_candidates.min() < 0 or self.goal_candidates.max() >= N):
            raise ValueError(f"{where}: a goal candidate is not a state in [0, {N})")


def build_transitions(cells: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """``(N, 3) int32`` next state for MoveForward, RotateLeft, RotateRight.

    A move into a blocked or outside cell leaves the pose unchanged (Sec. V: a grid world).
    """
    index = {(int(i), int(j)): c for c, (i, j) in enumerate(cells[::4])}
    N = len(cells)
    T = np.empty((N, 3), dtype=np.int32)
    for s in range(N):
        c, h = s // 4, int(headings[s])
        di, dj = HEADING_VECTORS[h]
        nxt = index.get((int(cells[s, 0] + di), int(cells[s, 1] + dj)))
        T[s, MOVE_FORWARD] = s if nxt is None else nxt * 4 + h
        T[s, ROTATE_LEFT] = c * 4 + (h - 1) % 4
        T[s, ROTATE_RIGHT] = c * 4 + (h + 1) % 4
    return T


def all_pairs_distances(transitions: np.ndarray) -> np.ndarray:
    """``(N, N) int16`` fewest actions from state ``s`` (row) to state ``g`` (column).

    Bellman iteration ``D[s, g] = 1 + min_a D[T[s, a], g]`` with ``D[g, g] = 0``,
    vectorised over all goals at once; unreachable pairs are ``UNREACHABLE``.
    """
    N = len(transitions)
    big = np.int32(1 << 20)
    D = np.full((N, N), big, dtype=np.int32)
    np.fill_diagonal(D, 0)
    diag = np.arange(N)
    while True:
        nxt = np.minimum(np.minimum(D[transitions[:, 0]], D[transitions[:, 1]]), D[transitions[:, 2]]) + 1
        nxt[diag, diag] = 0
        nxt = np.minimum(nxt, D)
        if np.array_equal(nxt, D):
            break
        D = nxt
    if D[D < big].max(initial=0) > np.iinfo(np.int16).max:
        raise ValueError("scene too large for int16 distances")
    return np.where(D >= big, UNREACHABLE, D).astype(np.int16)


def build_graph(spec: SceneSpec, progress: bool = False) -> SceneGraph:
    """Render every pose of ``spec`` and tabulate the graph (seconds; cache with :func:`load_scene`)."""
    free = spec.free_cells
    cells = np.repeat(free, 4, axis=0)
    headings = np.tile(np.arange(4), len(free))
    N = len(cells)
    obs = np.empty((N, VIEW_SIZE, VIEW_SIZE, 3), dtype=np.uint8)
    content = np.empty(N, dtype=np.float32)
    objects = np.empty(N, dtype=np.int64)
    it = range(N)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"rendering {spec.name}", leave=False)
    for s in it:
        obs[s], ids = render_view(spec, tuple(cells[s]), int(headings[s]), return_ids=True)
        content[s], objects[s] = view_content(spec, ids)
    T = build_transitions(cells, headings)
    goal_ok = (content >= MIN_GOAL_CONTENT) & (objects >= MIN_GOAL_OBJECTS)
    g = SceneGraph(spec.name, obs, T, all_pairs_distances(T), cells.astype(np.int64), headings.astype(np.int64),
                   np.flatnonzero(goal_ok).astype(np.int64), content, spec, "generated")
    g.validate()
    return g


# ---------------------------------------------------------------------------------- cache

def _code_digest() -> str:
    here = Path(__file__).parent
    h = hashlib.sha256()
    for name in ("spec.py", "render.py", "graph.py"):
        h.update((here / name).read_bytes())
    return h.hexdigest()[:12]


def cache_dir() -> Path:
    """Where built scenes are kept: ``$MGVN_CACHE`` or ``~/.cache/mgvn``."""
    return Path(os.environ.get("MGVN_CACHE", Path.home() / ".cache" / "mgvn"))


def cache_path(spec: SceneSpec) -> Path:
    return cache_dir() / f"{spec.name}-{spec.digest()}-{_code_digest()}.npz"


_MEMO: dict[str, SceneGraph] = {}


def load_scene(category: str, seed: int = 0, progress: bool = False) -> SceneGraph:
    """The graph of views of room ``category``/``seed``: from memory, the disk cache, or built.

    ``category`` is one of ``Bathroom``, ``Bedroom``, ``LivingRoom``, ``Kitchen``.
    The returned graph is shared: treat its arrays as read-only.
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown scene category {category!r}; choose one of {', '.join(CATEGORIES)}")
    spec = generate_scene(category, seed)
    path = cache_path(spec)
    key = str(path)
    if key in _MEMO:
        return _MEMO[key]
    graph = None
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                graph = SceneGraph(spec.name, z["observations"], z["transitions"], z["distances"], z["cells"],
                                   z["headings"], z["goal_candidates"], z["content"], spec, "generated")
            graph.validate(str(path))
            # cheap checks that the tables belong to this spec (a changed file is rebuilt)
            if not (np.array_equal(graph.cells, np.repeat(spec.free_cells, 4, axis=0))
                    and np.array_equal(graph.headings, np.tile(np.arange(4), len(spec.free_cells)))
                    and np.array_equal(graph.transitions, build_transitions(graph.cells, graph.headings))
                    and (np.diagonal(graph.distances) == 0).all()):
                raise ValueError(f"{path}: tables do not match the scene spec")
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            graph = None  # a damaged or changed cache file is rebuilt, never trusted
    if graph is None:
        graph = build_graph(spec, progress=progress)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
        os.close(fd)
        try:
            np.savez(tmp, observations=graph.observations, transitions=graph.transitions,
                     distances=graph.distances, cells=graph.cells, headings=graph.headings,
                     goal_candidates=graph.goal_candidates, content=graph.content)
            os.replace(tmp, path)  # atomic: a killed build leaves no half-written scene
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    for arr in (graph.observations, graph.transitions, graph.distances):
        arr.setflags(write=False)
    _MEMO[key] = graph
    return graph
