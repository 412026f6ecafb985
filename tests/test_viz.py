"""mgvn.viz: the meshcat server's hygiene (loopback only, lazy, no orphans), scenes, plots, the explorer."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from mgvn.evaluation import RandomPolicy, ShortestPathPolicy

meshcat = pytest.importorskip("meshcat")


# ---------------------------------------------------------------- sockets, from /proc

def _socket_inodes(pid: int) -> set[str]:
    out = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(target[len("socket:["):-1])
    return out


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state held by ``pid`` (IPv4 and IPv6)."""
    inodes = _socket_inodes(pid)
    found = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: TCP_LISTEN
                continue
            hexaddr, hexport = f[1].split(":")
            raw = bytes.fromhex(hexaddr)
            if v6:  # four little-endian 32-bit words
                raw = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                addr = socket.inet_ntop(socket.AF_INET6, raw)
            else:
                addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
            found.append((addr, int(hexport, 16)))
    return found


def _gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")  # a zombie no longer serves anything


def _wait_gone(pid: int, timeout: float = 6.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if _gone(pid):
            return True
        time.sleep(0.05)
    return _gone(pid)


pytestmark = pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="the server tests read /proc (Linux)")

_OWNER = textwrap.dedent("""
    import sys, threading, time
    from mgvn.viz import server
    if sys.argv[1] == "thread":  # started off the main thread: no PR_SET_PDEATHSIG, the watcher alone
        box = []
        t = threading.Thread(target=lambda: box.append(server.get_server()))
        t.start(); t.join()
        s = box[0]
    else:
        s = server.get_server()
    print(s.pid, s.zmq_url, s.web_url, flush=True)
    time.sleep(120)
""")


def _spawn_owner(where: str = "main"):
    """A separate Python process that starts a server; returns (process, server pid, zmq url, web url)."""
    proc = subprocess.Popen([sys.executable, "-c", _OWNER, where], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline().split()
    assert len(line) == 3, f"the owner process printed {line!r}"
    return proc, int(line[0]), line[1], line[2]


# ---------------------------------------------------------------- the server

def test_server_listens_on_loopback_only():
    owner, pid, zmq_url, web_url = _spawn_owner()
    try:
        listening = _listening(pid)
        assert len(listening) >= 2, listening  # the zmq socket and the web server
        for addr, port in listening:
            assert addr in ("127.0.0.1", "::1"), f"the meshcat server listens on {addr}:{port}"
        assert zmq_url.startswith("tcp://127.0.0.1:") and web_url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(web_url, timeout=5) as r:  # it serves the viewer, on loopback
            assert b"<html" in r.read(2000).lower()
    finally:
        owner.kill()
        owner.wait()
    assert _wait_gone(pid)


@pytest.mark.parametrize("sig,where", [(signal.SIGKILL, "main"), (signal.SIGTERM, "main"),
                                       (signal.SIGKILL, "thread")])
def test_killing_the_owner_leaves_no_server(sig, where):
    owner, pid, _, _ = _spawn_owner(where)
    assert not _gone(pid)
    owner.send_signal(sig)
    owner.wait()
    assert _wait_gone(pid), f"meshcat server {pid} outlived its owner (signal {sig.name})"


def test_clean_shutdown_and_one_server_per_process():
    from mgvn.viz import server

    a = server.get_server()
    try:
        assert server.get_server() is a
        assert server.running_server() is a
        pid = a.pid
    finally:
        server.shutdown()
    assert server.running_server() is None
    assert _wait_gone(pid, 3.0)


def test_a_scene_without_live_view_starts_no_server(bathroom):
    code = textwrap.dedent("""
        from mgvn.scenes import load_scene
        from mgvn.viz import server
        from mgvn.viz.meshcat_scene import RoomView, show_static
        view = RoomView(load_scene("Bathroom", 0))
        html = show_static(view).data
        assert len(html) > 100_000
        assert server.running_server() is None and server._SERVER is None
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_server_child_exits_when_parent_is_gone():
    # the child's own guard: started with a parent pid that is not its parent, it exits at once
    r = subprocess.run([sys.executable, "-m", "mgvn.viz.server", "--parent-pid", "1"], timeout=30,
                       capture_output=True, text=True)
    assert r.returncode == 0 and "zmq_url" not in r.stdout


# ---------------------------------------------------------------- the 3D scene

def _objects(view) -> int:
    from meshcat.servers.tree import walk

    return sum(node.object is not None for node in walk(view.window.tree))


def test_room_view_draws_every_box_and_embeds_statically(bathroom):
    from mgvn.viz.meshcat_scene import RoomView, record_episode, show_static

    view = RoomView(bathroom)
    n_room = _objects(view)
    assert n_room == len(bathroom.spec.boxes) + 2  # every box, the floor and the grid
    goal = int(bathroom.choose_goals(1)[0])
    start = int(np.flatnonzero(bathroom.distances[:, goal] == 9)[0])
    view.add_goal(goal)
    view.add_episode("random", record_episode(bathroom, RandomPolicy(), start, goal, 50, seed=3))
    view.add_episode("oracle", record_episode(bathroom, ShortestPathPolicy(bathroom), start, goal, 50))
    # goal: disc, pin, head, arrow; each episode: a path and an agent of two parts
    assert _objects(view) == n_room + 4 + 2 * 3
    html = view.vis.static_html()
    assert "MeshCat.Viewer" in html and view.window.tree.animation is not None  # the agents move
    assert html.count("handle_command_bytearray") >= _objects(view)
    assert 'src="http' not in html and "https://" not in html.split("<script>")[0]  # self-contained
    embed = show_static(view).data
    assert "<iframe srcdoc=" in embed and "&lt;script&gt;" not in embed[:200]


def test_record_episode_follows_the_protocol(bathroom):
    from mgvn.viz.meshcat_scene import record_episode

    goal = int(bathroom.goal_candidates[0])
    start = int(np.argmax(bathroom.distances[:, goal]))
    states = record_episode(bathroom, ShortestPathPolicy(bathroom), start, goal, 500)
    assert states[0] == start and states[-1] == goal
    assert len(states) - 1 == bathroom.distances[start, goal]
    walk = record_episode(bathroom, RandomPolicy(), start, goal, 7, seed=1)
    assert len(walk) <= 8 and all(bathroom.transitions[a, :].tolist().count(b) >= 1 for a, b in zip(walk, walk[1:]))


def test_cell_maps(bathroom):
    from mgvn.viz.meshcat_scene import RoomView, distance_map, success_map

    goal = int(bathroom.goal_candidates[3])
    d = distance_map(bathroom, goal)
    assert d.shape == (bathroom.num_states // 4,) and np.nanmin(d) == 0
    s = success_map(bathroom, ShortestPathPolicy(bathroom), goal, max_steps=200)
    assert np.all(s == 1.0)
    r = success_map(bathroom, RandomPolicy(), goal, max_steps=5)
    assert 0 <= r.min() and r.max() <= 1 and r.mean() < 1
    view = RoomView(bathroom)
    view.add_cell_map(s)
    with pytest.raises(ValueError):
        view.add_cell_map(s[:-1])


def test_live_view_replays_the_scene_into_the_server(bathroom):
    from mgvn.viz import server
    from mgvn.viz.meshcat_scene import RoomView, show_live

    view = RoomView(bathroom)
    try:
        html = show_live(view).data
        assert server.running_server() is not None and "http://127.0.0.1:" in html
        live_page = server.live_window().get_scene()
        assert live_page.count("viewer.handle_command_bytearray") == view.static_html().count("viewer.handle_command_bytearray")
    finally:
        server.shutdown()


def test_viz_mode_switch(monkeypatch):
    from mgvn.viz.meshcat_scene import viz_mode

    monkeypatch.delenv("MGVN_VIZ", raising=False)
    assert viz_mode() == "static"
    monkeypatch.setenv("MGVN_VIZ", "live")
    assert viz_mode() == "live" and viz_mode("static") == "static"
    with pytest.raises(ValueError):
        viz_mode("vr")


# ---------------------------------------------------------------- plots

def test_plots_return_figures(bathroom):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from mgvn.viz import learning_curves, record_episode, top_down, view_gallery
    from mgvn.viz.meshcat_scene import distance_map

    frames = np.arange(1, 11) * 2000
    fig = learning_curves({"a3c": (frames, np.random.rand(3, 10)), "one seed": (frames, np.random.rand(10))},
                          references={"random": 0.2})
    assert isinstance(fig, Figure) and len(fig.axes[0].collections) == 1  # one band: the 3-seed curve
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["a3c (3 seeds)", "one seed (1 seed)", "random"]
    bare = learning_curves({"a3c": (frames, np.random.rand(3, 10))}, legend=None)
    assert bare.axes[0].get_legend() is None
    assert bare.axes[0].get_legend_handles_labels()[1] == ["a3c (3 seeds)"]  # still there for a shared legend
    with pytest.raises(ValueError):
        learning_curves({"bad": (frames, np.zeros((2, 9)))})
    goal = int(bathroom.goal_candidates[0])
    path = record_episode(bathroom, ShortestPathPolicy(bathroom), 0, goal, 100)
    assert isinstance(top_down(bathroom, {"oracle": path}, [goal], 0), Figure)
    assert isinstance(top_down(bathroom, goals=[goal], values=distance_map(bathroom, goal)), Figure)
    assert isinstance(view_gallery(bathroom.observations[:5], list("abcde"), ncols=3), Figure)
    matplotlib.pyplot.close("all")


# ---------------------------------------------------------------- the explorer

def test_action_probs_of_the_reference_policies(bathroom):
    states = np.arange(bathroom.num_states)
    goals = np.full(len(states), int(bathroom.goal_candidates[0]))
    assert np.allclose(RandomPolicy().action_probs(states, goals), 1 / 3)
    p = ShortestPathPolicy(bathroom).action_probs(states, goals)
    assert p.shape == (len(states), 3) and np.allclose(p.sum(1), 1)
    D = bathroom.distances[:, goals[0]]
    nxt = D[bathroom.transitions]
    assert np.all((p > 0) == (nxt == nxt.min(1, keepdims=True)))


def test_explorer_has_one_frame_per_step(bathroom):
    import ipywidgets as w

    from mgvn.viz.explorer import episode_panel, explore, rollout

    goal = int(bathroom.goal_candidates[5])
    start = int(np.flatnonzero(bathroom.distances[:, goal] == 6)[0])
    ep = rollout(bathroom, ShortestPathPolicy(bathroom), start, goal, 40, name="oracle")
    assert ep.success and ep.length == 6 and ep.probs.shape == (7, 3)
    panel = episode_panel(ep)
    sliders = [c for c in panel.children[-1].children if isinstance(c, w.IntSlider)]
    assert sliders and sliders[0].max == ep.length
    def stacks_in(widget):
        if isinstance(widget, w.Stack):
            return [widget]
        return [s for c in getattr(widget, "children", ()) for s in stacks_in(c)]

    stacks = stacks_in(panel)  # the agent's views, the maps and the step panels
    assert len(stacks) == 3 and all(len(s.children) == ep.length + 1 for s in stacks)

    class NoProbs:
        def reset(self, mask):
            pass

        def act(self, states, goals, rng):
            return np.zeros(len(states), dtype=int)

    ex = explore(bathroom, {"random": RandomPolicy(), "oracle": ShortestPathPolicy, "still": NoProbs()},
                 num_goals=2, max_steps=12)
    by_scene = ex.children[1]
    by_goal = by_scene.children[0]
    assert len(by_goal.children) == 2 and all(len(s.children) == 3 for s in by_goal.children)
    walk = rollout(bathroom, NoProbs(), start, goal, 12)
    assert walk.probs is None and walk.length == 12


def test_explorer_probabilities_of_a_recurrent_policy(bathroom):
    from mgvn.viz.explorer import rollout

    class Counting:
        """Its memory is a step counter that act and action_probs both advance (like NetworkPolicy)."""

        def reset(self, mask):
            self.t = 0

        def _step(self):
            self.t += 1
            return self.t

        def act(self, states, goals, rng):
            t = self._step()
            return np.array([0 if t % 2 else 1])

        def action_probs(self, states, goals):
            t = self._step()
            p = np.array([1.0, 0.0, 0.0]) if t % 2 else np.array([0.0, 1.0, 0.0])
            return p[None]

    goal = int(bathroom.goal_candidates[0])
    start = int(np.argmax(bathroom.distances[:, goal]))
    ep = rollout(bathroom, Counting(), start, goal, max_steps=10)
    assert ep.length > 0
    # the probability of each action taken is 1: probs line up with the memory act used
    assert np.all(ep.probs[np.arange(ep.length), ep.actions] == 1.0)


def test_health_traces_draws_one_line_per_run_and_skips_missing_values():
    import matplotlib

    matplotlib.use("Agg")
    from mgvn.viz.plots import health_traces

    rows = [{"frames": 8000 * i, "entropy": 1.0 - 0.1 * i, "invdm_acc": None, "encoder_dead": 0.2} for i in range(1, 5)]
    fig = health_traces({"a": rows, "b": rows[:2]}, keys=("entropy", "invdm_acc"))
    ent, acc = fig.axes[:2]
    assert [len(line.get_xdata()) for line in ent.get_lines()] == [4, 2]
    assert acc.get_lines() == []
    import pytest

    with pytest.raises(ValueError, match="unknown"):
        health_traces({"a": rows}, keys=("loss",))


def test_the_four_methods_have_four_colours():
    from mgvn.viz.plots import agent_color

    colours = {agent_color(m) for m in ("a3c", "invdm", "mgcl", "invdm+mgcl (3 seeds)")}
    assert len(colours) == 4 and agent_color("invdm (2 seeds)") == agent_color("invdm")


def test_every_line_of_fig7_has_its_own_colour_and_a_network_keeps_it_across_panels():
    from mgvn.experiments import FIG7_BASELINES, FIG7_PROPOSED
    from mgvn.viz.plots import agent_color

    labels = (*FIG7_PROPOSED, *FIG7_BASELINES, "oracle", "random")
    assert len({agent_color(m, i) for i, m in enumerate(labels)}) == len(labels)
    # the index in a panel does not matter: a panel with one network colours it as a panel with both
    assert agent_color("multibranch", 0) == agent_color("multibranch", 1) == agent_color("invdm+mgcl multibranch")
    assert agent_color("dqn+her (3 seeds)") != agent_color("dqn (3 seeds)")


def test_learning_curve_band_is_the_sample_std_over_seeds_and_styles_apply_per_label():
    import matplotlib

    matplotlib.use("Agg")
    from mgvn.viz import learning_curves

    frames = np.array([2000, 4000])
    seeds = np.array([[0.0, 10.0], [2.0, 20.0], [4.0, 30.0]])
    fig = learning_curves({"a3c": (frames, seeds), "a3c stored": (frames, seeds + 1)},
                          line_styles={"a3c stored": {"linestyle": ":", "color": "k"}})
    ax = fig.axes[0]
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    want = seeds.std(0, ddof=1)  # 2 and 10, not numpy's default ddof=0
    mean = seeds.mean(0)
    assert np.isclose(band.max(), (mean + want).max()) and np.isclose(band.min(), (mean - want).min())
    live, stored = ax.get_lines()[:2]
    assert live.get_linestyle() == "-" and stored.get_linestyle() == ":" and stored.get_color() == "k"


def test_step_marks_colour_each_step_by_its_label_and_stack_revisits(bathroom, monkeypatch):
    from mgvn.viz import meshcat_scene
    from mgvn.viz.meshcat_scene import RoomView

    seen = {}
    real = meshcat_scene._box_mesh

    def capture(boxes, colors=None):
        seen["boxes"], seen["colors"] = [np.asarray(b) for b in boxes], colors
        return real(boxes, colors)

    monkeypatch.setattr(meshcat_scene, "_box_mesh", capture)
    s0 = 0
    turn = int(bathroom.transitions[s0, 1])  # same cell, another heading
    states, labels = [s0, turn, s0, s0], [3, 3, 0, 0]
    palette = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0.5, 0.5, 0.5)]
    view = RoomView(bathroom)
    view.add_step_marks("walk", states, labels, palette)
    lo = np.array([b[0] for b in seen["boxes"]])
    assert len(lo) == 4 and seen["colors"] == [palette[c] for c in labels]
    assert lo[2, 2] > lo[0, 2] and lo[3, 2] > lo[2, 2]  # the pose visited three times stacks three blocks
    assert lo[1, 2] == lo[0, 2] and not np.allclose(lo[1, :2], lo[0, :2])  # another heading: beside, not on top
    with pytest.raises(ValueError, match="one length"):
        view.add_step_marks("bad", states, labels[:-1], palette)
