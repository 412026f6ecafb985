"""The episode explorer: step through an episode and see what the agent saw and what it chose.

::

    explore(scene, {"random": RandomPolicy(), "oracle": ShortestPathPolicy(scene)}, num_goals=2)

For every scene, goal and policy the explorer runs one episode (the same start
for every policy of a goal) and precomputes every step's panels: the
first-person view, the goal view, a top-down map with the path so far and the
policy's action probabilities. The pickers and the step slider only switch
between precomputed children of ``ipywidgets.Stack`` widgets, wired with
``jslink`` in the browser, so the explorer keeps working in a static page (the
built book) where no kernel runs: its state is embedded in the page.

Action probabilities come from ``policy.action_probs(states, goals) -> (B, 3)``
when the policy has that method. The episode is first run with ``act``; then the
policy is reset and ``action_probs`` is called once per step along the same
states, so a recurrent policy whose ``action_probs`` advances its memory as
``act`` does (``mgvn.a3c.NetworkPolicy``) reports the probabilities it acted on,
and so does one whose ``action_probs`` has no side effects.
"""

from __future__ import annotations

import html
import io
from typing import Mapping, Sequence

import numpy as np

from ..scenes.graph import ACTION_NAMES, SceneGraph
from ..scenes.spec import CELL
from .plots import _EXTRA_COLORS, AGENT_COLORS, GOAL_COLOR

__all__ = ["explore", "episode_panel", "rollout", "top_down_image", "Episode"]

VIEW_PX = 168  # the 84x84 views drawn at twice their size
PANEL_CSS = "font-family: var(--pst-font-family-base, sans-serif); font-size: 13px; line-height: 1.35;"


class Episode:
    """One recorded episode: ``states (T+1,)``, ``actions (T,)``, ``probs (T+1, 3)`` or ``None``."""

    def __init__(self, scene, name, start, goal, states, actions, probs):
        self.scene, self.name, self.start, self.goal = scene, name, int(start), int(goal)
        self.states, self.actions, self.probs = states, actions, probs

    @property
    def success(self) -> bool:
        return int(self.states[-1]) == self.goal

    @property
    def length(self) -> int:
        return len(self.actions)


def rollout(scene: SceneGraph, policy, start: int, goal: int, max_steps: int = 40, seed: int = 0,
            name: str = "policy") -> Episode:
    """Run ``policy`` (the :mod:`mgvn.evaluation` protocol) from ``start`` until ``goal`` or ``max_steps``.

    ``probs`` ``(T+1, 3)`` are replayed afterwards along the visited states (module docstring).
    """
    rng = np.random.default_rng(seed)
    g = np.array([int(goal)])
    policy.reset(np.ones(1, dtype=bool))
    s = int(start)
    states, actions = [s], []
    for _ in range(int(max_steps)):
        if s == goal:
            break
        a = int(np.asarray(policy.act(np.array([s]), g, rng))[0])
        actions.append(a)
        s = int(scene.transitions[s, a])
        states.append(s)
    probs = None
    if callable(getattr(policy, "action_probs", None)):
        policy.reset(np.ones(1, dtype=bool))
        probs = np.stack([np.asarray(policy.action_probs(np.array([x]), g), dtype=float).reshape(3) for x in states])
        policy.reset(np.ones(1, dtype=bool))
    return Episode(scene, name, start, goal, np.asarray(states, np.int64), np.asarray(actions, np.int64), probs)


# ------------------------------------------------------------------------- images

def _png(img) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _view_png(scene: SceneGraph, state: int) -> bytes:
    from PIL import Image

    obs = scene.observations[int(state)]
    return _png(Image.fromarray(obs).resize((VIEW_PX, VIEW_PX), Image.NEAREST))


def _rgb255(c) -> tuple[int, int, int]:
    return tuple(int(round(float(v) * 255)) for v in c[:3])


def _cell_colors(spec) -> dict[tuple[int, int], tuple[float, float, float]]:
    """The colour of each furniture cell seen from above: its piece's biggest box."""
    out = {}
    for f in spec.furniture:
        big = max(f.boxes, key=lambda b: (b.hi[0] - b.lo[0]) * (b.hi[1] - b.lo[1]) * (1 + b.hi[2]))
        for c in f.cells:
            out[tuple(c)] = big.color
    return out


def top_down_image(scene: SceneGraph, path: Sequence[int] = (), goal: int | None = None,
                   color=AGENT_COLORS["random"], cell_px: int = 26):
    """A PIL image of the room from above (north up): furniture, doors and windows, the goal, the path so far.

    The agent stands at ``path[-1]``, drawn as a triangle pointing along its heading.
    """
    from PIL import Image, ImageDraw

    spec = scene.spec
    m = cell_px // 2  # the walls' band
    W, D = spec.width, spec.depth
    img = Image.new("RGB", (W * cell_px + 2 * m, D * cell_px + 2 * m), (90, 90, 96))
    dr = ImageDraw.Draw(img)

    def px(i, j):  # top-left pixel of cell (i, j); north is up
        return m + i * cell_px, m + (D - 1 - j) * cell_px

    floor = _rgb255(spec.floor_color)
    furn = _cell_colors(spec)
    for i in range(W):
        for j in range(D):
            x, y = px(i, j)
            fill = _rgb255(furn[(i, j)]) if (i, j) in furn else floor
            dr.rectangle([x, y, x + cell_px - 1, y + cell_px - 1], fill=fill,
                         outline=tuple(int(0.8 * v) for v in floor))
    for b in spec.decor:  # on the wall band
        x0, x1 = b.lo[0] / CELL * cell_px + m, b.hi[0] / CELL * cell_px + m
        y0, y1 = (D - b.hi[1] / CELL) * cell_px + m, (D - b.lo[1] / CELL) * cell_px + m
        if x1 - x0 < y1 - y0:  # on an east or west wall
            x0, x1 = (0, m - 2) if x0 < m + 1 else (img.width - m + 2, img.width)
        else:
            y0, y1 = (0, m - 2) if y0 < m + 1 else (img.height - m + 2, img.height)
        dr.rectangle([x0, y0, x1, y1], fill=_rgb255(b.color))

    def centre(s):
        i, j = scene.cells[int(s)]
        x, y = px(i, j)
        return x + cell_px / 2, y + cell_px / 2

    def triangle(s, fill, scale=0.42, outline=None):
        cx, cy = centre(s)
        h = int(scene.headings[int(s)])
        fwd = np.array([(0, -1), (1, 0), (0, 1), (-1, 0)][h], float)  # image coordinates, y down
        side = np.array([-fwd[1], fwd[0]])
        r = scale * cell_px
        pts = [(cx + r * fwd[0], cy + r * fwd[1]),
               (cx - 0.7 * r * fwd[0] + 0.8 * r * side[0], cy - 0.7 * r * fwd[1] + 0.8 * r * side[1]),
               (cx - 0.7 * r * fwd[0] - 0.8 * r * side[0], cy - 0.7 * r * fwd[1] - 0.8 * r * side[1])]
        dr.polygon(pts, fill=fill, outline=outline)

    if goal is not None:
        cx, cy = centre(goal)
        r = 0.46 * cell_px
        dr.ellipse([cx - r, cy - r, cx + r, cy + r], fill=_rgb255(GOAL_COLOR))
        triangle(goal, (120, 90, 0), 0.36)
    path = [int(s) for s in path]
    if path:
        pts = [centre(s) for s in path]
        cx, cy = pts[0]
        dr.rectangle([cx - 4, cy - 4, cx + 4, cy + 4], fill=(30, 30, 30))
        if len(pts) > 1:
            dr.line(pts, fill=_rgb255(color), width=max(2, cell_px // 8), joint="curve")
        triangle(path[-1], _rgb255(color), 0.45, outline=(255, 255, 255))
    return img


# ------------------------------------------------------------------------- widgets

def _bars_html(ep: Episode, t: int, color) -> str:
    s = int(ep.states[t])
    d = int(ep.scene.distances[s, ep.goal])
    T = ep.length
    rows = []
    if t < T:
        status = f"next action: <b>{ACTION_NAMES[int(ep.actions[t])]}</b>"
    elif ep.success:
        status = "<b>goal reached</b>"
    else:
        status = f"<b>stopped</b> at the step limit ({T})"
    if ep.probs is not None:
        p = ep.probs[t]
        hexc = "#%02x%02x%02x" % _rgb255(color)
        for a, name in enumerate(ACTION_NAMES):
            chosen = t < T and int(ep.actions[t]) == a
            rows.append(
                f'<tr><td style="padding:1px 6px 1px 0;{"font-weight:bold;" if chosen else ""}">{name}</td>'
                f'<td style="padding:1px 0"><div style="width:110px;height:12px;background:#e5e7eb">'
                f'<div style="width:{110 * float(p[a]):.1f}px;height:12px;background:{hexc}"></div></div></td>'
                f'<td style="padding:1px 0 1px 6px;font-variant-numeric:tabular-nums">{float(p[a]):.2f}</td></tr>')
        table = f'<div style="margin-top:6px">action probabilities</div><table style="border-collapse:collapse">{"".join(rows)}</table>'
    else:
        table = '<div style="margin-top:6px;color:#666">(this policy has no <code>action_probs</code>)</div>'
    return (f'<div style="{PANEL_CSS}margin-top:6px">step <b>{t}</b> of {T}<br>distance to goal: <b>{d}</b> actions<br>'
            f'{status}{table}</div>')


def episode_panel(ep: Episode, color=None, cell_px: int = 22):
    """The widget for one episode: views, map and probabilities per step, a step slider and a play button."""
    import ipywidgets as w

    if color is None:
        color = AGENT_COLORS.get(ep.name.lower().split()[0], _EXTRA_COLORS[0])
    T = ep.length
    view_layout = w.Layout(width=f"{VIEW_PX}px", height=f"{VIEW_PX}px")  # one Layout model shared by all views
    views = [w.Image(value=_view_png(ep.scene, s), format="png", layout=view_layout) for s in ep.states]
    maps = []
    map_layout = None
    for t in range(T + 1):
        img = top_down_image(ep.scene, ep.states[: t + 1], ep.goal, color, cell_px)
        if map_layout is None:
            map_layout = w.Layout(width=f"{img.width}px", height=f"{img.height}px")
        maps.append(w.Image(value=_png(img), format="png", layout=map_layout))
    infos = [w.HTML(_bars_html(ep, t, color)) for t in range(T + 1)]
    stacks = [w.Stack(children, selected_index=0) for children in (views, maps, infos)]
    slider = w.IntSlider(value=0, min=0, max=T, step=1, description="step", continuous_update=True,
                         layout=w.Layout(width="420px"))
    play = w.Play(value=0, min=0, max=T, step=1, interval=350, description="play")
    w.jslink((play, "value"), (slider, "value"))
    for st in stacks:
        w.jslink((slider, "value"), (st, "selected_index"))
    goal_view = w.Image(value=_view_png(ep.scene, ep.goal), format="png", layout=view_layout)

    def titled(title, child):
        return w.VBox([w.HTML(f'<div style="{PANEL_CSS}font-weight:bold">{html.escape(title)}</div>'), child],
                      layout=w.Layout(margin="0 14px 0 0"))

    shortest = int(ep.scene.distances[ep.start, ep.goal])
    outcome = (f"reached the goal in {T} steps" if ep.success else f"did not reach the goal in {T} steps")
    head = w.HTML(f'<div style="{PANEL_CSS}"><b>{html.escape(ep.name)}</b> on {html.escape(ep.scene.name)}, '
                  f'start {ep.start}, goal {ep.goal}: {outcome} (shortest path {shortest}).</div>')
    # views side by side with the step's numbers under them, the map on the right: fits a 680 px column
    views_row = w.HBox([titled("agent's view", stacks[0]), titled("goal view", goal_view)])
    body = w.HBox([w.VBox([views_row, stacks[2]]), titled("map (north up)", stacks[1])],
                  layout=w.Layout(flex_flow="row wrap", align_items="flex-start"))
    return w.VBox([head, body, w.HBox([play, slider])])


def _make_policy(spec, scene):
    if hasattr(spec, "act") and not isinstance(spec, type):
        return spec
    return spec(scene)


def _default_start(scene: SceneGraph, goal: int, rng: np.random.Generator, lo: int = 8, hi: int = 14) -> int:
    d = scene.distances[:, goal]
    ok = np.flatnonzero((d >= lo) & (d <= hi))
    if len(ok) == 0:
        ok = np.flatnonzero(d > 0)
    return int(rng.choice(ok))


def explore(scenes: SceneGraph | Sequence[SceneGraph], policies: Mapping[str, object] | None = None,
            goals: Sequence[int] | None = None, num_goals: int = 2, start: int | None = None,
            max_steps: int = 40, seed: int = 0):
    """The episode explorer: pick a scene, a goal and a policy, then step through the episode.

    ``policies`` maps a name to a policy object or to a function ``scene -> policy``
    (default: ``random`` and ``oracle``); ``goals`` (state ids, for a single
    scene) or ``num_goals`` spread over each room; ``start`` (single scene) or a
    seeded start 8 to 14 actions from each goal, the same for every policy.
    Every combination is precomputed (see the module docstring), so keep them few.
    """
    import ipywidgets as w

    from ..evaluation import RandomPolicy, ShortestPathPolicy

    if isinstance(scenes, SceneGraph):
        scenes = [scenes]
    scenes = list(scenes)
    if policies is None:
        policies = {"random": lambda s: RandomPolicy(), "oracle": ShortestPathPolicy}
    if not policies:
        raise ValueError("give at least one policy")
    if (goals is not None or start is not None) and len(scenes) != 1:
        raise ValueError("goals and start name states of one scene: give a single scene with them")
    names = list(policies)
    picker = w.ToggleButtons(options=names, value=names[0], style={"button_width": "90px"})
    scene_pages = []
    goal_pickers = []
    for k, scene in enumerate(scenes):
        rng = np.random.default_rng([seed, k])
        gs = [int(x) for x in (goals if goals is not None else scene.choose_goals(num_goals, seed=seed))]
        goal_pages = []
        for gi, goal in enumerate(gs):
            s0 = int(start) if start is not None else _default_start(scene, goal, rng)
            pages = []
            for pi, name in enumerate(names):
                policy = _make_policy(policies[name], scene)
                ep = rollout(scene, policy, s0, goal, max_steps, seed=seed + 1000 * gi + pi, name=name)
                pages.append(episode_panel(ep))
            by_policy = w.Stack(pages, selected_index=0)
            w.jslink((picker, "index"), (by_policy, "selected_index"))
            goal_pages.append(by_policy)
        goal_picker = w.Dropdown(options=[(f"goal {i + 1}: state {g}", i) for i, g in enumerate(gs)], value=0,
                                 description="goal", style={"description_width": "40px"},
                                 layout=w.Layout(width="230px"))
        by_goal = w.Stack(goal_pages, selected_index=0)
        w.jslink((goal_picker, "index"), (by_goal, "selected_index"))
        goal_pickers.append(goal_picker)
        scene_pages.append(by_goal)
    by_scene = w.Stack(scene_pages, selected_index=0)
    goal_stack = w.Stack(goal_pickers, selected_index=0)  # each scene has its own goal list
    scene_picker = w.Dropdown(options=[(s.name, i) for i, s in enumerate(scenes)], value=0, description="scene",
                              layout=w.Layout(width="230px"))
    w.jslink((scene_picker, "index"), (by_scene, "selected_index"))
    w.jslink((scene_picker, "index"), (goal_stack, "selected_index"))
    # a single scene needs no scene picker
    policy_label = w.HTML(f'<div style="{PANEL_CSS}padding:4px 6px 0 16px">policy</div>')
    controls = w.HBox(([scene_picker] if len(scenes) > 1 else []) + [goal_stack, policy_label, picker],
                      layout=w.Layout(flex_flow="row wrap"))
    return w.VBox([controls, by_scene], layout=w.Layout(border="1px solid #ddd", padding="8px"))
