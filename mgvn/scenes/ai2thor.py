"""Import the AI2-THOR scene dumps of Zhu et al. (2017) into a :class:`SceneGraph`.

A dump is an HDF5 file with one row per state:

- ``observation``: ``(N, H, W, 3) uint8`` first-person RGB views (300x400 in the dumps);
- ``resnet_feature``: ``(N, ...)``, optional; read only to check ``N``;
- ``location``: ``(N, 2)`` (x, z) in metres on the 0.5 m grid;
- ``rotation``: ``(N,)`` heading in degrees, a multiple of 90 (clockwise, 0 = +z);
- ``graph``: ``(N, 4) int`` next state per [MoveForward, RotateRight, RotateLeft,
  MoveBackward], -1 where blocked;
- ``shortest_path_distance``: ``(N, N)`` steps between states, -1 or 1000 where unreachable.

Mapped onto the paper's world: views area-averaged to 84x84; our actions
[MoveForward, RotateLeft, RotateRight] are the dump's columns [0, 2, 1] (the
paper has no MoveBackward), a blocked move (-1) leaves the pose unchanged.
Poses: cell ``(i, j)`` = (x, z) / 0.5 m, shifted to start at 0 (AI2-THOR's +z is
our north, +x our east), heading = rotation / 90 mod 4 (0 = north, clockwise, as
on generated scenes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .graph import UNREACHABLE, SceneGraph, all_pairs_distances
from .render import VIEW_SIZE
from .spec import CELL

REQUIRED = ("observation", "location", "rotation", "graph", "shortest_path_distance")
DUMP_COLUMNS = (0, 2, 1)  # dump columns of our MoveForward, RotateLeft, RotateRight
DUMP_UNREACHABLE = (-1, 1000)  # both appear in the published dumps
_GRID_TOL = 0.05  # cells: how far a location may sit off the 0.5 m grid (float noise)
_ANGLE_TOL = 0.5  # degrees


def _area_weights(n_in: int, n_out: int) -> np.ndarray:
    """``(n_out, n_in) float32``: row ``o`` averages the input span ``[o, o+1) * n_in / n_out``."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    lo, hi = edges[:-1, None], edges[1:, None]
    pix = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, pix + 1) - np.maximum(lo, pix), 0, None)
    return (overlap / overlap.sum(1, keepdims=True)).astype(np.float32)


def resize_area(images: np.ndarray, size: int = VIEW_SIZE) -> np.ndarray:
    """Area-average ``images: (B, H, W, 3) uint8`` to ``(B, size, size, 3) uint8`` (any ``H, W``)."""
    B, H, W, C = images.shape
    ry, rx = _area_weights(H, size), _area_weights(W, size)
    x = images.astype(np.float32)
    x = np.einsum("oh,bhwc->bowc", ry, x, optimize=True)
    x = np.einsum("pw,bowc->bopc", rx, x, optimize=True)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _fail(path: Path, problem: str):
    raise ValueError(f"{path}: {problem}")


def load_ai2thor_dump(path, name: str | None = None, goal_candidates=None) -> SceneGraph:
    """Read a Zhu et al. HDF5 scene dump into a :class:`SceneGraph` (``source="ai2thor"``, ``spec=None``).

    ``name`` defaults to the file's stem (``bathroom_02``); ``goal_candidates``
    (state ids) defaults to every state, since a dump says nothing about content.

    ``distances`` are the fewest of *our three* actions between states, computed
    from the mapped transitions, so that the oracle, SPL and ``info["distance"]``
    mean the same as on generated scenes.
    DEVIATION: the dump's own ``shortest_path_distance`` counts the dump's four
    actions (MoveBackward included); it is checked and kept, as ``int16`` with -1
    for unreachable, in the returned graph's ``dump_distances`` attribute
    (book: How we read the paper, read-dump-distances).

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the
    file and the problem for anything malformed.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such AI2-THOR scene dump")
    if not h5py.is_hdf5(path):
        _fail(path, "not an HDF5 file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        _fail(path, f"cannot be read as HDF5 ({e})")
    with f:
        missing = [k for k in REQUIRED if not _read(path, k, lambda k=k: k in f)]
        if missing:
            _fail(path, f"missing dataset(s) {missing}; a scene dump holds {list(REQUIRED)}")
        ds = {}
        for k in REQUIRED + ("resnet_feature",):
            if k == "resnet_feature" and not _read(path, k, lambda: k in f):
                continue
            obj = _read(path, k, lambda k=k: f[k])
            if not isinstance(obj, h5py.Dataset):
                _fail(path, f"'{k}' is a group, expected a dataset")
            ds[k] = obj
        obs_ds = ds["observation"]
        if obs_ds.ndim != 4 or obs_ds.shape[-1] != 3 or obs_ds.shape[1] < 1 or obs_ds.shape[2] < 1:
            _fail(path, f"'observation' has shape {obs_ds.shape}, expected (N, H, W, 3)")
        if obs_ds.dtype != np.uint8:
            _fail(path, f"'observation' has dtype {obs_ds.dtype}, expected uint8")
        N = obs_ds.shape[0]
        if N == 0:
            _fail(path, "'observation' holds no states (N = 0)")
        if "resnet_feature" in ds and (ds["resnet_feature"].ndim < 1 or ds["resnet_feature"].shape[0] != N):
            _fail(path, f"'resnet_feature' has shape {ds['resnet_feature'].shape}, expected ({N}, ...) "
                        f"to match the {N} observations")
        location = _numeric(path, ds["location"], "location", (N, 2))
        rotation = _numeric(path, ds["rotation"], "rotation", (N,))
        graph = _numeric(path, ds["graph"], "graph", (N, 4))
        dist = ds["shortest_path_distance"]
        if dist.ndim != 2 or dist.shape[0] != dist.shape[1]:
            _fail(path, f"'shortest_path_distance' has shape {dist.shape}, expected a square (N, N) matrix")
        dist = _numeric(path, dist, "shortest_path_distance", (N, N))
        # observations in chunks: a 676-state dump is ~240 MB as uint8, ~1 GB as float
        obs = np.empty((N, VIEW_SIZE, VIEW_SIZE, 3), dtype=np.uint8)
        for a in range(0, N, 64):
            obs[a:a + 64] = resize_area(_read(path, "observation", lambda a=a: obs_ds[a:a + 64]))

    # poses
    cells_f = (location - location.min(0)) / CELL
    cells = np.rint(cells_f).astype(np.int64)
    off = np.abs(cells_f - cells).max(1)
    if (off > _GRID_TOL).any():
        s = int(np.argmax(off))
        _fail(path, f"'location' of state {s} {location[s].tolist()} is not on the {CELL} m grid")
    quarter = rotation / 90.0
    off = np.abs(quarter - np.rint(quarter)) * 90.0
    if (off > _ANGLE_TOL).any():
        s = int(np.argmax(off))
        _fail(path, f"'rotation' of state {s} is {rotation[s]:g} degrees, not a multiple of 90")
    headings = (np.rint(quarter).astype(np.int64) % 4)
    key = cells[:, 0] * 4 * (cells[:, 1].max() + 1) + cells[:, 1] * 4 + headings
    uniq, first, counts = np.unique(key, return_index=True, return_counts=True)
    if (counts > 1).any():
        s = int(first[np.argmax(counts > 1)])
        dup = np.flatnonzero(key == key[s])[:2].tolist()
        _fail(path, f"states {dup} share one pose (cell {cells[s].tolist()}, rotation {rotation[s]:g})")

    # transitions
    if not np.all(graph == np.rint(graph)):
        _fail(path, "'graph' holds non-integer state ids")
    graph = graph.astype(np.int64)
    bad = (graph < -1) | (graph >= N)
    if bad.any():
        s, a = (int(v) for v in np.argwhere(bad)[0])
        _fail(path, f"'graph' sends state {s} by action column {a} to state {graph[s, a]}, "
                    f"which does not exist (states are 0..{N - 1}, -1 = blocked)")
    cols = graph[:, list(DUMP_COLUMNS)]
    transitions = np.where(cols < 0, np.arange(N)[:, None], cols).astype(np.int32)

    # the dump's distances: checked, then kept alongside ours
    if not np.all(dist == np.rint(dist)):
        _fail(path, "'shortest_path_distance' holds non-integer values")
    dist = dist.astype(np.int64)
    unreachable = np.isin(dist, DUMP_UNREACHABLE)
    bad = ~unreachable & ((dist < 0) | (dist > np.iinfo(np.int16).max))
    if bad.any():
        s, g = (int(v) for v in np.argwhere(bad)[0])
        _fail(path, f"'shortest_path_distance'[{s}, {g}] = {dist[s, g]}; expected a step count or -1/1000 (unreachable)")
    if np.any(np.diagonal(dist) != 0):
        s = int(np.flatnonzero(np.diagonal(dist) != 0)[0])
        _fail(path, f"'shortest_path_distance'[{s}, {s}] = {dist[s, s]}, expected 0")
    dump_distances = np.where(unreachable, UNREACHABLE, dist).astype(np.int16)

    if goal_candidates is None:
        cands = np.arange(N, dtype=np.int64)
    else:
        cands = np.asarray(goal_candidates)
        if cands.ndim != 1 or len(cands) == 0 or not np.issubdtype(cands.dtype, np.integer):
            _fail(path, f"goal_candidates must be a non-empty 1-D list of state ids, got {goal_candidates!r}")
        if cands.min() < 0 or cands.max() >= N:
            _fail(path, f"goal_candidates {cands.tolist()} name states outside 0..{N - 1}")
        cands = np.unique(cands).astype(np.int64)

    scene = SceneGraph(name or path.stem, obs, transitions, all_pairs_distances(transitions), cells, headings,
                       cands, content=None, spec=None, source="ai2thor")
    scene.validate(str(path))
    scene.dump_distances = dump_distances
    for arr in (scene.observations, scene.transitions, scene.distances):
        arr.setflags(write=False)
    return scene


def _read(path: Path, key: str, fn):
    """``fn()``, an h5py access to dataset ``key``; a damaged file's error becomes a ``ValueError`` naming both."""
    try:
        return fn()
    except (OSError, KeyError, RuntimeError, TypeError, ValueError) as e:
        # h5py reports a damaged object header or data block as any of these
        _fail(path, f"dataset '{key}' cannot be read, the file may be damaged ({type(e).__name__}: {e.args[0] if e.args else e})")


def _numeric(path: Path, ds, key: str, shape: tuple) -> np.ndarray:
    """Dataset ``ds`` (named ``key``) as a finite float/int array of ``shape``, or a ``ValueError``."""
    if ds.shape != shape:
        _fail(path, f"'{key}' has shape {ds.shape}, expected {shape} (N = {shape[0]} states, from 'observation')")
    if not (np.issubdtype(ds.dtype, np.integer) or np.issubdtype(ds.dtype, np.floating)):
        _fail(path, f"'{key}' has dtype {ds.dtype}, expected numbers")
    a = _read(path, key, lambda: ds[()])
    if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
        _fail(path, f"'{key}' holds NaN or infinite values")
    return a
