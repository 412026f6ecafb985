"""A room in 3D with meshcat, drawn from the same :class:`~mgvn.scenes.spec.SceneSpec` the renderer uses.

Record an episode, then publish the recording (as in Tedrake's notebooks)::

    scene = load_scene("Bathroom", 0)
    view = RoomView(scene)                                   # room, grid cells
    view.add_goal(goal)
    view.add_episode("random", record_episode(scene, RandomPolicy(), start, goal, 80))
    view.add_episode("oracle", record_episode(scene, ShortestPathPolicy(scene), start, goal, 80))
    view.show()                                              # static embed (book) or live viewer

A :class:`RoomView` keeps its own copy of the meshcat scene tree (a
:class:`RecordingWindow`), so building one and embedding it as a
self-contained page (``view.vis.static_html()``) starts no server and needs no
network. ``show(mode="live")`` (or ``MGVN_VIZ=live``) sends it to this
kernel's loopback-only server (:mod:`mgvn.viz.server`) instead.

Coordinates are the spec's: metres, x east, y north, z up; heading 0 = north
(+y) and headings turn clockwise seen from above.
"""

from __future__ import annotations

import html as _html
import os
from typing import Sequence

import numpy as np

import meshcat
import meshcat.geometry as g
import meshcat.transformations as tf
import umsgpack
from meshcat.animation import Animation
from meshcat.commands import Delete
from meshcat.path import Path
from meshcat.servers.tree import SceneTree, find_node, walk

from ..scenes.graph import SceneGraph
from ..scenes.spec import CELL, SceneSpec
from .plots import _EXTRA_COLORS, AGENT_COLORS, GOAL_COLOR  # one colour per agent, in 3D and in the plots

__all__ = ["RecordingWindow", "RoomView", "record_episode", "show", "show_static", "show_live",
           "distance_map", "success_map", "AGENT_COLORS", "viz_mode"]

STEPS_PER_SECOND = 4.0  # animation speed of an agent along its path
MODES = ("static", "live")


def _hex(rgb: Sequence[float]) -> int:
    r, gg, b = (int(round(float(np.clip(c, 0, 1)) * 255)) for c in rgb[:3])
    return (r << 16) | (gg << 8) | b


def viz_mode(mode: str | None = None) -> str:
    """``mode`` or ``$MGVN_VIZ`` (default ``static``): how :func:`show` displays a scene."""
    mode = (mode or os.environ.get("MGVN_VIZ", "static")).strip().lower()
    if mode not in MODES:
        raise ValueError(f"viz mode must be one of {', '.join(MODES)} (argument or MGVN_VIZ), got {mode!r}")
    return mode


# ------------------------------------------------------------------ a server-free window

_STATIC_TEMPLATE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>MeshCat</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>{mainminjs}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{commands}
{after}
</script>
</body>
</html>
"""


class RecordingWindow:
    """A stand-in for ``meshcat.visualizer.ViewerWindow`` that keeps the scene tree itself.

    It applies every command to its own tree exactly as meshcat's server does,
    so :meth:`get_scene` (behind ``Visualizer.static_html()``) gives the same
    self-contained page without a server. :meth:`attach` replays the scene
    into a live window and forwards what follows.
    """

    def __init__(self, collapse_controls: bool = True):
        self.tree = SceneTree()
        self.log: list[tuple[bytes, bytes, bytes]] = []  # (type, path, packed) in order, for replay
        self.live = None
        self.collapse_controls = collapse_controls
        self.web_url = None

    def send(self, command) -> None:
        data = command.lower()
        frames = (data["type"].encode(), data["path"].encode(), umsgpack.packb(data))
        self._apply(*frames)
        self.log.append(frames)
        if self.live is not None:
            self._forward(frames)

    def _apply(self, cmd: bytes, path: bytes, packed: bytes) -> None:
        # the bookkeeping of meshcat.servers.zmqserver.ZMQWebSocketBridge.handle_zmq
        parts = [p for p in path.decode().split("/") if p]
        cmd = cmd.decode()
        if cmd == "set_transform":
            find_node(self.tree, parts).transform = packed
        elif cmd == "set_object":
            node = find_node(self.tree, parts)
            node.object = packed
            node.properties = []
        elif cmd == "set_property":
            find_node(self.tree, parts).properties.append(packed)
        elif cmd == "set_animation":
            find_node(self.tree, parts).animation = packed
        elif cmd == "delete":
            if parts:
                parent = find_node(self.tree, parts[:-1])
                parent.pop(parts[-1], None)
            else:
                self.tree = SceneTree()

    def _forward(self, frames) -> None:
        self.live.zmq_socket.send_multipart(list(frames))
        self.live.zmq_socket.recv()

    def attach(self, live_window) -> None:
        """Show this scene in ``live_window`` (a connected ``ViewerWindow``): clear it, replay, then forward."""
        self.live = live_window
        self.web_url = live_window.web_url
        root = Delete(Path(("meshcat",))).lower()
        self._forward((b"delete", root["path"].encode(), umsgpack.packb(root)))
        for frames in self.log:
            self._forward(frames)

    def get_scene(self) -> str:
        """The scene as one self-contained HTML page (three.js and the viewer inlined)."""
        import base64

        commands = []
        for node in walk(self.tree):
            for blob in ([node.object] if node.object is not None else []) + list(node.properties) + \
                    ([node.transform] if node.transform is not None else []) + \
                    ([node.animation] if node.animation is not None else []):
                commands.append("viewer.handle_command_bytearray(Uint8Array.from(atob(\"%s\"), c => c.charCodeAt(0)));"
                                % base64.b64encode(blob).decode())
        main_js = os.path.join(os.path.dirname(meshcat.__file__), "viewer", "dist", "main.min.js")
        with open(main_js, encoding="utf-8") as f:
            mainminjs = f.read()
        # the dat.gui control panel starts closed, so it does not cover a small embedded scene
        after = "try { viewer.gui.close(); } catch (e) {}" if self.collapse_controls else ""
        return _STATIC_TEMPLATE.format(mainminjs=mainminjs, commands="\n".join(commands), after=after)

    # ViewerWindow's other methods, for code that calls them on any window
    def wait(self):
        return "ok"

    def open(self):
        raise RuntimeError("a recording window has no server: use show(view, mode='live')")


# --------------------------------------------------------------------------- episodes

def record_episode(scene: SceneGraph, policy, start: int, goal: int, max_steps: int = 200,
                   seed: int = 0) -> np.ndarray:
    """States ``(T + 1,) int64`` of one episode of ``policy`` from ``start`` until ``goal`` or ``max_steps``.

    ``policy`` follows the protocol of :mod:`mgvn.evaluation` (``reset(mask)``,
    ``act(states, goals, rng)``), batched here to one environment.
    """
    rng = np.random.default_rng(seed)
    states = [int(start)]
    policy.reset(np.ones(1, dtype=bool))
    s = int(start)
    for _ in range(int(max_steps)):
        if s == goal:
            break
        a = int(np.asarray(policy.act(np.array([s]), np.array([goal]), rng))[0])
        s = int(scene.transitions[s, a])
        states.append(s)
    return np.asarray(states, dtype=np.int64)


def _pose_matrix(x: float, y: float, heading: int | float, z: float = 0.0) -> np.ndarray:
    # heading turns clockwise from +y: a rotation of -heading * 90 degrees about z
    return tf.translation_matrix([x, y, z]) @ tf.rotation_matrix(-np.pi / 2 * heading, [0, 0, 1])


def _box_mesh(boxes: Sequence[tuple[Sequence[float], Sequence[float]]], colors=None):
    """One ``TriangularMeshGeometry`` of axis-aligned boxes ``(lo, hi)``, optionally coloured per box."""
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.uint32)
    verts, faces, cols = [], [], []
    for n, (lo, hi) in enumerate(boxes):
        lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
        verts.append(lo + corners * (hi - lo))
        faces.append(tris + 8 * n)
        if colors is not None:
            cols.append(np.repeat(np.asarray(colors[n], np.float32)[None], 8, 0))
    return g.TriangularMeshGeometry(np.concatenate(verts), np.concatenate(faces),
                                    None if colors is None else np.concatenate(cols))


# ------------------------------------------------------------------------------- scene

class RoomView:
    """A room drawn in meshcat with goals, episodes and per-cell maps on top.

    ``scene`` is a :class:`SceneGraph` (with its ``spec``) or a bare
    :class:`SceneSpec`. ``vis`` is the ``meshcat.Visualizer`` (on a
    :class:`RecordingWindow`); ``vis.static_html()`` is the self-contained page.
    """

    def __init__(self, scene: SceneGraph | SceneSpec, wall_opacity: float = 0.35, grid: bool = True):
        if isinstance(scene, SceneSpec):
            self.scene, self.spec = None, scene
        else:
            if scene.spec is None:
                raise ValueError(f"{scene.name}: the 3D view needs the scene's spec (an imported scene has none)")
            self.scene, self.spec = scene, scene.spec
        self.window = RecordingWindow()
        self.vis = meshcat.Visualizer(window=self.window)
        self.episodes: dict[str, np.ndarray] = {}
        self._colors: dict[str, tuple] = {}
        self._draw_room(wall_opacity, grid)
        self.frame_camera()

    # ---------------------------------------------------------------- the room
    def _draw_room(self, wall_opacity: float, grid: bool) -> None:
        spec, vis = self.spec, self.vis["room"]
        W, D = spec.width * CELL, spec.depth * CELL
        floor = g.Box([W, D, 0.02])
        vis["floor"].set_object(floor, g.MeshLambertMaterial(color=_hex(spec.floor_color)))
        vis["floor"].set_transform(tf.translation_matrix([W / 2, D / 2, -0.01]))
        if grid:
            pts = []
            for i in range(spec.width + 1):
                pts += [[i * CELL, 0, 0.003], [i * CELL, D, 0.003]]
            for j in range(spec.depth + 1):
                pts += [[0, j * CELL, 0.003], [W, j * CELL, 0.003]]
            dark = tuple(0.55 * c for c in spec.floor_color)
            vis["grid"].set_object(g.LineSegments(g.PointsGeometry(np.array(pts, np.float32).T),
                                                  g.LineBasicMaterial(color=_hex(dark))))
        counts: dict[str, int] = {}
        for box in spec.boxes:
            lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)
            key = "walls" if box.kind == "wall" else ("decor" if box.kind in ("door", "window", "picture") else "furniture")
            n = counts[key] = counts.get(key, 0) + 1
            name = f"{box.name.replace('/', '_').replace(' ', '_')}_{n}"
            if box.kind == "wall":
                mat = g.MeshLambertMaterial(color=_hex(box.color), opacity=wall_opacity, transparent=True,
                                            depthWrite=False)
            elif key == "decor" and lo[1] < 0.05 * CELL:
                # decor on the south wall faces away from the default camera and would hide the room
                mat = g.MeshLambertMaterial(color=_hex(box.color), opacity=0.5, transparent=True, depthWrite=False)
            else:
                mat = g.MeshLambertMaterial(color=_hex(box.color))
            vis[key][name].set_object(g.Box(list(np.maximum(hi - lo, 1e-3))), mat)
            vis[key][name].set_transform(tf.translation_matrix((lo + hi) / 2))

    def frame_camera(self, elevation_deg: float = 64.0, azimuth_deg: float = 0.0, distance: float | None = None,
                     hide_grid_axes: bool = True) -> None:
        """Point meshcat's camera at the room centre from the south (azimuth 0), above, at ``elevation_deg``."""
        W, D = self.spec.width * CELL, self.spec.depth * CELL
        centre = np.array([W / 2, D / 2, 0.9])
        if distance is None:
            distance = 0.75 * max(W, D) + 1.3
        el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
        offset = distance * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        # meshcat's orbit controls always look at the world origin: put the room's centre there
        self.vis.set_transform(tf.translation_matrix(-centre))
        # /Cameras/default/rotated is y-up: world (x, y, z) is (x, z, -y) there
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [offset[0], offset[2], -offset[1]])
        if hide_grid_axes:
            self.vis["/Grid"].set_property("visible", False)
            self.vis["/Axes"].set_property("visible", False)
        self.vis["/Background"].set_property("top_color", [0.93, 0.94, 0.96])
        self.vis["/Background"].set_property("bottom_color", [0.78, 0.80, 0.84])

    # ---------------------------------------------------------------- markers
    def _require_graph(self) -> SceneGraph:
        if self.scene is None:
            raise ValueError("goals and episodes need the SceneGraph, not only its spec")
        return self.scene

    def _pose(self, state: int) -> tuple[float, float, int]:
        sc = self._require_graph()
        i, j = sc.cells[state]
        return (i + 0.5) * CELL, (j + 0.5) * CELL, int(sc.headings[state])

    def add_goal(self, goal: int, name: str | None = None, color=GOAL_COLOR) -> None:
        """Mark the goal pose: a disc on its cell, a pin above it and an arrow along its heading."""
        x, y, h = self._pose(goal)
        v = self.vis["goals"][name or f"goal_{goal}"]
        mat = g.MeshLambertMaterial(color=_hex(color))
        v.set_transform(_pose_matrix(x, y, h))
        v["disc"].set_object(g.Cylinder(0.02, 0.21), g.MeshLambertMaterial(color=_hex(color), opacity=0.8))
        v["disc"].set_transform(tf.translation_matrix([0, 0, 0.012]) @ tf.rotation_matrix(np.pi / 2, [1, 0, 0]))
        v["pin"].set_object(g.Cylinder(1.3, 0.02), mat)
        v["pin"].set_transform(tf.translation_matrix([0, 0, 0.65]) @ tf.rotation_matrix(np.pi / 2, [1, 0, 0]))
        v["head"].set_object(g.Sphere(0.09), mat)
        v["head"].set_transform(tf.translation_matrix([0, 0, 1.35]))
        v["arrow"].set_object(g.Cylinder(0.3, radiusTop=0.0, radiusBottom=0.1), mat)
        v["arrow"].set_transform(tf.translation_matrix([0, 0.3, 1.25]))

    def _color_for(self, name: str, color=None):
        if color is None:
            color = AGENT_COLORS.get(name.lower().split()[0] if name else "", None)
        if color is None:
            color = _EXTRA_COLORS[len(self._colors) % len(_EXTRA_COLORS)]
        self._colors[name] = tuple(color)
        return tuple(color)

    def add_path(self, name: str, states: Sequence[int], color=None, width: float = 0.07) -> None:
        """Draw the cells an episode visited as a flat ribbon on the floor (one colour per episode)."""
        color = self._color_for(name, color)
        sc = self._require_graph()
        k = list(self._colors).index(name)
        off = (k % 4 - 1.5) * 0.06  # episodes side by side, so overlapping paths stay visible
        z = 0.006 + 0.004 * k
        cells = sc.cells[np.asarray(states)]
        segs, seen = [], set()
        for a, b in zip(cells[:-1], cells[1:]):
            key = tuple(sorted((tuple(a), tuple(b))))
            if key in seen or tuple(a) == tuple(b):
                continue
            seen.add(key)
            p = (np.minimum(a, b) + 0.5) * CELL + off
            q = (np.maximum(a, b) + 0.5) * CELL + off
            segs.append(((p[0] - width / 2, p[1] - width / 2, z), (q[0] + width / 2, q[1] + width / 2, z + 0.01)))
        p0 = (cells[0] + 0.5) * CELL + off
        segs.append(((p0[0] - 1.5 * width, p0[1] - 1.5 * width, z), (p0[0] + 1.5 * width, p0[1] + 1.5 * width, z + 0.012)))
        self.vis["paths"][name].set_object(_box_mesh(segs), g.MeshBasicMaterial(color=_hex(color)))

    def add_episode(self, name: str, states: Sequence[int], color=None, path: bool = True,
                    animate: bool = True) -> None:
        """An agent (a sphere with a cone along its heading) and, with ``path``, the path it takes.

        Every episode added to the view is animated together: all start at once,
        move ``STEPS_PER_SECOND`` steps a second and loop after the longest ends.
        """
        states = np.asarray(states, dtype=np.int64)
        if states.ndim != 1 or len(states) == 0:
            raise ValueError("states must be a non-empty 1-D sequence of state ids")
        self.episodes[name] = states
        color = self._color_for(name, color)
        if path:
            self.add_path(name, states, color)
        agent = self.vis["agents"][name]
        mat = g.MeshPhongMaterial(color=_hex(color))
        agent["body"].set_object(g.Sphere(0.15), mat)
        agent["body"].set_transform(tf.translation_matrix([0, 0, 0.4]))
        agent["nose"].set_object(g.Cylinder(0.3, radiusTop=0.0, radiusBottom=0.11), mat)
        agent["nose"].set_transform(tf.translation_matrix([0, 0.25, 0.4]))
        agent.set_transform(_pose_matrix(*self._pose(int(states[0]))))
        if animate:
            self._animate()

    def _animate(self) -> None:
        fps = 30
        per_step = int(round(fps / STEPS_PER_SECOND))
        longest = max(len(s) for s in self.episodes.values())
        end = (longest - 1 + 6) * per_step  # hold every agent at its last pose for 6 steps, then loop
        anim = Animation(default_framerate=fps)
        for name, states in self.episodes.items():
            agent = self.vis["agents"][name]
            unwrapped = 0  # keep turns to +-90 degrees (interpolation takes the short way)
            prev = None
            for t, s in enumerate(states):
                x, y, h = self._pose(int(s))
                if prev is not None:
                    unwrapped += ((h - prev + 2) % 4) - 2
                else:
                    unwrapped = h
                prev = h
                with anim.at_frame(agent, t * per_step) as frame:
                    frame.set_transform(_pose_matrix(x, y, unwrapped))
            with anim.at_frame(agent, end) as frame:
                frame.set_transform(_pose_matrix(x, y, unwrapped))
        self.vis.set_animation(anim, play=True, repetitions=10_000)

    def add_step_marks(self, name: str, states: Sequence[int], labels: Sequence[int], colors: Sequence,
                       size: float = 0.09) -> None:
        """One small block per step of an episode, coloured ``colors[labels[t]]`` (e.g. its loop-closure class).

        A step's block sits on its cell, pushed towards its heading, so the four headings of a
        cell stay apart; a pose visited again stacks its blocks upwards, one per visit.
        """
        sc = self._require_graph()
        states, labels = np.asarray(states, dtype=np.int64), np.asarray(labels, dtype=np.int64)
        if states.shape != labels.shape or states.ndim != 1:
            raise ValueError(f"states and labels must be 1-D and of one length, got {states.shape} and {labels.shape}")
        visits: dict[int, int] = {}
        boxes, cols = [], []
        for s, c in zip(states.tolist(), labels.tolist()):
            x, y, h = self._pose(s)
            dx, dy = np.sin(np.pi / 2 * h) * 0.22, np.cos(np.pi / 2 * h) * 0.22  # heading 0 looks along +y
            z = 0.01 + 1.2 * size * visits.get(s, 0)
            visits[s] = visits.get(s, 0) + 1
            boxes.append(((x + dx - size / 2, y + dy - size / 2, z), (x + dx + size / 2, y + dy + size / 2, z + size)))
            cols.append(colors[c])
        self.vis["marks"][name].set_object(_box_mesh(boxes, cols),
                                           g.MeshBasicMaterial(color=0xFFFFFF, vertexColors=True))

    def add_cell_map(self, values: np.ndarray, name: str = "value_map", cmap: str = "viridis",
                     vmin: float | None = None, vmax: float | None = None) -> None:
        """Colour every free cell by ``values`` ``(C,)``, one per cell of ``scene.cells[::4]`` (NaN: left out)."""
        import matplotlib

        sc = self._require_graph()
        cells = sc.cells[::4]
        values = np.asarray(values, dtype=float)
        if values.shape != (len(cells),):
            raise ValueError(f"values must have shape ({len(cells)},), one per free cell, got {values.shape}")
        ok = np.isfinite(values)
        lo = np.nanmin(values) if vmin is None else vmin
        hi = np.nanmax(values) if vmax is None else vmax
        norm = (values - lo) / max(hi - lo, 1e-12)
        colors = matplotlib.colormaps[cmap](np.clip(norm, 0, 1))[:, :3]
        m = 0.03
        boxes = [(((i * CELL) + m, (j * CELL) + m, 0.001), (((i + 1) * CELL) - m, ((j + 1) * CELL) - m, 0.004))
                 for (i, j), k in zip(cells, ok) if k]
        self.vis["maps"][name].set_object(_box_mesh(boxes, colors[ok]),
                                          g.MeshBasicMaterial(color=0xFFFFFF, vertexColors=True))

    # ---------------------------------------------------------------- output
    def static_html(self) -> str:
        return self.vis.static_html()

    def show(self, mode: str | None = None, height: int = 420):
        return show(self, mode=mode, height=height)

    def _repr_html_(self) -> str:
        return show_static(self).data


# ---------------------------------------------------------------------------- display

def _visualizer(view) -> meshcat.Visualizer:
    return view.vis if isinstance(view, RoomView) else view


def show_static(view, height: int = 420):
    """An ``IPython.display.HTML`` iframe whose ``srcdoc`` is the self-contained scene (no server, no network)."""
    from IPython.display import HTML

    page = _visualizer(view).static_html()
    return HTML(f'<div class="mgvn-meshcat" style="height: {int(height)}px; width: 100%; overflow: hidden; '
                f'resize: vertical"><iframe srcdoc="{_html.escape(page, quote=True)}" '
                f'style="width: 100%; height: 100%; border: none" loading="eager"></iframe></div>')


def show_live(view, height: int = 420):
    """Show the scene in this kernel's meshcat server (started on first use, loopback only)."""
    from IPython.display import HTML

    from . import server

    vis = _visualizer(view)
    window = vis.window
    if not isinstance(window, RecordingWindow):
        raise TypeError("show_live needs a view built on a RecordingWindow (a RoomView)")
    window.attach(server.live_window())
    return HTML(f'<div style="height: {int(height)}px; width: 100%; overflow: hidden; resize: vertical">'
                f'<iframe src="{window.web_url}" style="width: 100%; height: 100%; border: none"></iframe></div>')


def show(view, mode: str | None = None, height: int = 420):
    """Display ``view``: ``static`` (the default; works in the built book) or ``live`` (``MGVN_VIZ``)."""
    return show_live(view, height) if viz_mode(mode) == "live" else show_static(view, height)


# ---------------------------------------------------------------------------- cell maps

def distance_map(scene: SceneGraph, goal: int) -> np.ndarray:
    """``(C,)`` fewest actions to ``goal`` from each free cell (the best of its four headings)."""
    d = scene.distances[:, goal].astype(float)
    d[d < 0] = np.nan
    return np.nanmin(d.reshape(-1, 4), axis=1)


def success_map(scene: SceneGraph, policy, goal: int, max_steps: int = 100, repeats: int = 1,
                seed: int = 0) -> np.ndarray:
    """``(C,)`` fraction of episodes from each free cell (all headings, ``repeats`` each) reaching ``goal``.

    All ``N * repeats`` episodes run side by side under the policy protocol.
    """
    rng = np.random.default_rng(seed)
    start = np.repeat(np.arange(scene.num_states), repeats)
    goals = np.full(len(start), int(goal))
    state = start.copy()
    done = state == goals
    policy.reset(np.ones(len(start), dtype=bool))
    for _ in range(int(max_steps)):
        if done.all():
            break
        a = np.asarray(policy.act(state, goals, rng))
        state = np.where(done, state, scene.transitions[state, a])
        done |= state == goals
    return done.reshape(-1, 4 * repeats).mean(1)
