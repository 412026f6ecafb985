"""matplotlib helpers in one style; each returns its ``Figure`` so chapters and exercises can reuse it.

- :func:`learning_curves`: mean ± std bands in the paper's metric (episodes per 2000 frames);
- :func:`top_down`: a room from above with goals, a start and episode paths;
- :func:`view_gallery`: a grid of first-person views;
- :func:`claim_intervals`: the claims' estimates with their 95% intervals, coloured by verdict
  (:mod:`mgvn.claims`).

Colours per agent are :data:`AGENT_COLORS`, shared with the 3D scenes and the explorer.
"""

from __future__ import annotations

import contextlib
from typing import Mapping, Sequence

import numpy as np

from ..scenes.spec import CELL

__all__ = ["STYLE", "style", "agent_color", "learning_curves", "health_traces", "top_down", "view_gallery", "AGENT_COLORS",
           "GOAL_COLOR", "claim_intervals", "VERDICT_COLORS"]

# One colour per kind of agent, the same here, in the 3D scenes and in the explorer.
AGENT_COLORS = {"random": (0.90, 0.33, 0.10), "oracle": (0.13, 0.47, 0.90), "trained": (0.20, 0.70, 0.25),
                "a3c": (0.20, 0.70, 0.25), "invdm": (0.60, 0.30, 0.80), "mgcl": (0.85, 0.20, 0.55),
                "invdm+mgcl": (0.05, 0.55, 0.60),
                # Fig. 7: the two networks, alone and as InvDM+MgCl's labels, and the baselines
                "single-branch": (0.95, 0.75, 0.1), "multibranch": (0.1, 0.75, 0.75),
                "icm": (0.55, 0.35, 0.2), "dqn": (0.45, 0.45, 0.45), "dqn+her": (0.1, 0.1, 0.1),
                "tdvn": (0.45, 0.25, 0.65)}
AGENT_COLORS.update({f"invdm+mgcl {m}": AGENT_COLORS[m] for m in ("single-branch", "multibranch")})
_EXTRA_COLORS = [(0.95, 0.75, 0.1), (0.1, 0.75, 0.75), (0.55, 0.35, 0.2), (0.4, 0.4, 0.4)]
GOAL_COLOR = (1.0, 0.78, 0.05)

STYLE = {
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.frameon": False,
    "lines.linewidth": 1.8,
}

HEADING_MARKERS = ("^", ">", "v", "<")  # north, east, south, west


@contextlib.contextmanager
def style():
    """The mgvn plot style, as a context (``rcParams`` restored afterwards)."""
    import matplotlib as mpl

    # Only the style's own keys are set and restored: plt.rc_context would also restore
    # ``interactive``, which switches off the notebook's inline display after the first figure.
    saved = {k: mpl.rcParams[k] for k in STYLE}
    mpl.rcParams.update(STYLE)
    try:
        yield
    finally:
        mpl.rcParams.update(saved)


def agent_color(name: str, index: int = 0):
    """The colour of an agent named ``name`` ("random", "oracle", "a3c", "invdm (3 seeds)", ...): that of the
    longest name of :data:`AGENT_COLORS` it starts with, else ``index`` in a fixed cycle."""
    key = name.lower() if name else ""
    for k in sorted(AGENT_COLORS, key=len, reverse=True):  # longest first: "invdm+mgcl" before "invdm"
        if key.startswith(k):
            return AGENT_COLORS[k]
    return _EXTRA_COLORS[index % len(_EXTRA_COLORS)]


def _frames_axis(ax) -> None:
    """Training frames on the x axis as 50k, 100k, ..."""
    import matplotlib.pyplot as plt

    ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda x, _: f"{x / 1000:g}k" if abs(x) >= 1000 else f"{x:g}"))


def learning_curves(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], ax=None,
                    ylabel: str = "episodes per 2000 frames", xlabel: str = "training frames",
                    title: str | None = None, references: Mapping[str, float] | None = None,
                    legend: str | None = "best", line_styles: Mapping[str, Mapping] | None = None):
    """Mean ± std over seeds of each curve (the sample std, ``ddof=1``).

    ``curves``: ``label -> (frames (T,), values (S, T))`` with ``S`` seeds (a
    ``(T,)`` ``values`` is one seed); ``references``: ``label -> y`` drawn as
    dashed horizontal lines (e.g. the random walk and the oracle).
    ``line_styles``: ``label -> matplotlib line options`` for some curves (e.g.
    ``{"color": ..., "linestyle": ":"}`` to set stored runs apart from live ones). ``legend``:
    a matplotlib ``loc``, or ``None`` for no legend (e.g. one shared legend for
    a grid of panels, built from ``ax.get_legend_handles_labels()``).
    """
    import matplotlib.pyplot as plt

    with style():
        if ax is None:
            fig, ax = plt.subplots(figsize=(6.4, 3.8))
        else:
            fig = ax.figure
        for k, (label, (frames, values)) in enumerate(curves.items()):
            frames = np.asarray(frames, dtype=float)
            values = np.atleast_2d(np.asarray(values, dtype=float))
            if values.shape[1] != len(frames):
                raise ValueError(f"{label}: values have {values.shape[1]} points per seed, frames {len(frames)}")
            seeds = values.shape[0]
            mean = values.mean(0)
            std = values.std(0, ddof=1) if seeds > 1 else np.zeros_like(mean)
            kw = {"color": agent_color(label, k), **(line_styles or {}).get(label, {})}
            c = kw["color"]
            ax.plot(frames, mean, label=f"{label} ({seeds} seed{'s' if seeds != 1 else ''})", **kw)
            if seeds > 1:
                ax.fill_between(frames, mean - std, mean + std, color=c, alpha=0.2, linewidth=0)
        for k, (label, y) in enumerate((references or {}).items()):
            ax.axhline(y, color=agent_color(label, k + len(curves)), linestyle="--", linewidth=1.2, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        _frames_axis(ax)
        if legend is not None:
            ax.legend(loc=legend, fontsize=9)
        fig.tight_layout()
    return fig


HEALTH_LABELS = {"episodes_per_2000_frames": "episodes per 2000 frames", "entropy": "policy entropy (nats)",
                 "encoder_dead": "dead encoder units (fraction)", "h_a_dead": "dead h_a units (fraction)",
                 "encoder_mean": "mean encoder output", "grad_norm": "gradient norm (before clipping)",
                 "invdm_acc": "InvDM accuracy", "policy_max_prob": "largest action probability"}


def health_traces(traces: Mapping[str, Sequence[Mapping]],
                  keys: Sequence[str] = ("episodes_per_2000_frames", "entropy", "encoder_dead")):
    """One panel per statistic of :func:`mgvn.diagnostics.trace_training`, one line per run.

    ``traces``: ``label -> rows`` (each row a dict with ``frames`` and the ``keys``;
    a ``None`` value, e.g. the InvDM accuracy of a run without InvDM, is skipped).
    """
    import matplotlib.pyplot as plt

    unknown = [k for k in keys if k not in HEALTH_LABELS]
    if unknown:
        raise ValueError(f"unknown statistics {unknown} (choose from {', '.join(HEALTH_LABELS)})")
    with style():
        ncol = 2 if len(keys) > 2 else len(keys)
        nrow = -(-len(keys) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.0 * nrow + 0.8), squeeze=False)
        for ax in axes.flat[len(keys):]:
            ax.axis("off")
        for ax, key in zip(axes.flat, keys):
            for k, (label, rows) in enumerate(traces.items()):
                pts = [(r["frames"], r[key]) for r in rows if r.get(key) is not None]
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, color=plt.get_cmap("tab10")(k % 10), label=label)
            ax.set_xlabel("training frames")
            ax.set_title(HEALTH_LABELS[key], fontsize=10)
            _frames_axis(ax)
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.tight_layout(rect=(0, 0.06 + 0.02 * len(traces) / 2, 1, 1))
        fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    return fig


def _furniture_patches(ax, spec):
    import matplotlib.patches as mpatches

    for f in spec.furniture:
        for b in f.boxes:
            ax.add_patch(mpatches.Rectangle((b.lo[0], b.lo[1]), b.hi[0] - b.lo[0], b.hi[1] - b.lo[1],
                                            facecolor=b.color, edgecolor=(0, 0, 0, 0.25), linewidth=0.5,
                                            zorder=1 + b.hi[2]))  # taller parts on top, as seen from above
    for b in spec.decor:
        ax.add_patch(mpatches.Rectangle((b.lo[0], b.lo[1]), max(b.hi[0] - b.lo[0], 0.06),
                                        max(b.hi[1] - b.lo[1], 0.06), facecolor=b.color, zorder=4))


def top_down(scene, paths: Mapping[str, Sequence[int]] | None = None, goals: Sequence[int] = (),
             start: int | None = None, ax=None, title: str | None = None, values: np.ndarray | None = None,
             cmap: str = "viridis", colorbar_label: str | None = None):
    """The room from above (metres, north up) with ``goals``, ``start`` and ``paths`` (``label -> states``).

    ``values`` ``(C,)``, one per free cell (``scene.cells[::4]``), colours the floor per cell.
    """
    import matplotlib.patches as mpatches
    import matplotlib.pyplot as plt

    spec = scene.spec
    W, D = spec.width * CELL, spec.depth * CELL
    with style():
        if ax is None:
            fig, ax = plt.subplots(figsize=(1.1 + 0.62 * spec.width, 0.7 + 0.62 * spec.depth))
        else:
            fig = ax.figure
        ax.add_patch(mpatches.Rectangle((0, 0), W, D, facecolor=spec.floor_color, edgecolor="0.25", linewidth=2,
                                        zorder=0.1))
        if values is not None:
            cells = scene.cells[::4]
            values = np.asarray(values, dtype=float)
            if values.shape != (len(cells),):
                raise ValueError(f"values must have shape ({len(cells)},), one per free cell")
            grid = np.full((spec.depth, spec.width), np.nan)
            grid[cells[:, 1], cells[:, 0]] = values
            im = ax.imshow(grid, origin="lower", extent=(0, W, 0, D), cmap=cmap, zorder=0.5, alpha=0.9)
            fig.colorbar(im, ax=ax, shrink=0.8, label=colorbar_label)
        for x in np.arange(0, W + 1e-9, CELL):
            ax.plot([x, x], [0, D], color="0.3", linewidth=0.3, alpha=0.5, zorder=0.6)
        for y in np.arange(0, D + 1e-9, CELL):
            ax.plot([0, W], [y, y], color="0.3", linewidth=0.3, alpha=0.5, zorder=0.6)
        _furniture_patches(ax, spec)

        def xy(states):
            return (scene.cells[np.asarray(states)] + 0.5) * CELL

        for k, (label, states) in enumerate((paths or {}).items()):
            states = np.asarray(states)
            p = xy(states) + (k - (len(paths) - 1) / 2) * 0.05  # side by side where paths overlap
            c = agent_color(label, k)
            ax.plot(p[:, 0], p[:, 1], color=c, linewidth=2, zorder=6, solid_capstyle="round",
                    label=f"{label} ({len(states) - 1} steps)")
            h = int(scene.headings[states[-1]])
            ax.plot(p[-1, 0], p[-1, 1], marker=HEADING_MARKERS[h], color=c, markersize=9, zorder=7,
                    markeredgecolor="white")
        for g in goals:
            (gx, gy), h = xy([g])[0], int(scene.headings[g])
            ax.plot(gx, gy, marker="o", markersize=16, color=GOAL_COLOR, markeredgecolor="0.2", zorder=5)
            ax.plot(gx, gy, marker=HEADING_MARKERS[h], markersize=7, color="0.15", zorder=5.5)
        if start is not None:
            (sx, sy), h = xy([start])[0], int(scene.headings[start])
            ax.plot(sx, sy, marker=HEADING_MARKERS[h], markersize=10, color="0.1", markeredgecolor="white",
                    zorder=8, label="start", linestyle="none")
        ax.set_xlim(-0.1, W + 0.1)
        ax.set_ylim(-0.1, D + 0.1)
        ax.set_aspect("equal")
        ax.grid(False)
        ax.set_xlabel("x (m, east)")
        ax.set_ylabel("y (m, north)")
        ax.set_title(title or scene.name)
        if paths or start is not None:
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
        fig.tight_layout()
    return fig


def view_gallery(images: np.ndarray | Sequence[np.ndarray], titles: Sequence[str] | None = None,
                 ncols: int = 6, size: float = 1.9, suptitle: str | None = None):
    """A grid of views ``(K, H, W, 3)``; e.g. ``view_gallery(scene.observations[states], titles)``."""
    import matplotlib.pyplot as plt

    images = list(images)
    if not images:
        raise ValueError("no images to show")
    ncols = min(ncols, len(images))
    nrows = -(-len(images) // ncols)
    with style():
        fig, axes = plt.subplots(nrows, ncols, figsize=(size * ncols, size * nrows + (0.3 if suptitle else 0)),
                                 squeeze=False)
        for k, ax in enumerate(axes.flat):
            ax.set_axis_off()
            if k < len(images):
                ax.imshow(images[k])
                if titles is not None:
                    ax.set_title(titles[k], fontsize=8)
        if suptitle:
            fig.suptitle(suptitle)
        fig.tight_layout()
    return fig


VERDICT_COLORS = {"reproduced": (0.13, 0.60, 0.25), "contradicted": (0.80, 0.15, 0.15),
                  "equivalent": (0.15, 0.40, 0.85), "inconclusive": (0.55, 0.55, 0.55),
                  "untestable": (0.80, 0.80, 0.80)}


def claim_intervals(records: Sequence[Mapping], ax=None, title: str | None = None, label_width: int = 38):
    """Each record of :func:`mgvn.claims.judge` as its estimate (dot) and 95% interval (bar), one row a record,
    in % of the oracle, coloured by verdict; the shaded band is the practical margin around zero.

    An untestable record is drawn hollow (its numbers do not judge the claim); one with no interval
    (a single seed, or a claim with no testable cell) is a dot alone or left blank. Returns the figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    rows = list(records)
    with style():
        if ax is None:
            fig, ax = plt.subplots(figsize=(8.5, 0.32 * len(rows) + 1.2))
        else:
            fig = ax.figure
        margin = max((float(r.get("margin", 0.05)) for r in rows), default=0.05)
        ax.axvspan(-100 * margin, 100 * margin, color=(0.9, 0.9, 0.95), zorder=0)
        ax.axvline(0, color="k", lw=0.8, zorder=1)
        for i, r in enumerate(rows):
            y = len(rows) - 1 - i
            c = VERDICT_COLORS.get(r["verdict"], (0.5, 0.5, 0.5))
            est, lo, hi = (100 * float("nan" if r[k] is None else r[k]) for k in ("estimate", "low", "high"))
            if np.isfinite(lo) and np.isfinite(hi):
                ax.plot([lo, hi], [y, y], color=c, lw=2.2, zorder=2)
            if np.isfinite(est):
                hollow = r["verdict"] == "untestable"
                ax.plot([est], [y], "o", color=c, mfc="white" if hollow else c, ms=6, zorder=3)
            elif not np.isfinite(lo):
                ax.annotate(r["verdict"], (0, y), xytext=(4, 0), textcoords="offset points", va="center",
                            fontsize=8, color=(0.35, 0.35, 0.35))
        labels = [(f"{r['claim']} {r['cell']}" if r["cell"] != "all" else r["claim"]) for r in rows]
        ax.set_yticks(range(len(rows))[::-1])
        ax.set_ylim(-0.8, len(rows) - 0.2)  # half a row of room above and below: no label on an axis
        ax.set_yticklabels([t if len(t) <= label_width else t[:label_width - 1] + "…" for t in labels], fontsize=8)
        ax.set_xlabel("difference, % of the oracle (Fig. 8: points of success)")
        ax.grid(axis="y", alpha=0)
        present = [v for v in VERDICT_COLORS if any(r["verdict"] == v for r in rows)]
        ax.legend([Line2D([], [], color=VERDICT_COLORS[v], marker="o", lw=2) for v in present], present,
                  loc="lower right", fontsize=8, frameon=True)
        if title:
            ax.set_title(title)
        fig.tight_layout()
    return fig


def fig8_transfer(results: Sequence[Mapping], labels: Mapping[str, str] | None = None, ax=None,
                  title: str | None = None):
    """Fig. 8's test in the training rooms against the held-out rooms: one point a run, with its controls.

    ``results``: result dicts whose ``held_out_eval["controls"]`` holds the test's controls
    (:func:`mgvn.generalisation.controls.evaluate_controls`; others are skipped). x: the run's success under
    the test protocol in its own training rooms; y: in the held-out rooms. A vertical stroke joins each
    point to the best control's held-out success on the same episodes (open tick): above the tick is what
    the target contributed. Dotted: the random walk in the training rooms (vertical) and the held-out ones
    (horizontal). Colour: the model (``labels`` maps a result's model, :func:`mgvn.experiments.fig8_model`,
    to its legend text); marker: the number of training rooms. Returns the figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from ..experiments import fig8_model as run_label

    runs = [r for r in results if (r.get("held_out_eval") or {}).get("controls")]
    palette = plt.get_cmap("tab10")
    markers = dict(zip(sorted({int(r["config"].get("rooms", 0)) for r in runs}), "osD^vP*X"))
    models = list(dict.fromkeys(run_label(r) for r in runs))
    labels = dict(labels or {})
    with style():
        if ax is None:
            fig, ax = plt.subplots(figsize=(6.4, 4.6))
        else:
            fig = ax.figure
        train_random, held_random = [], []
        for r in runs:
            c = r["held_out_eval"]["controls"]
            x, y = 100 * c["training"]["policy"], 100 * c["held_out"]["policy"]
            control = 100 * c["held_out"][c["held_out"]["best_control"]]
            colour = palette(models.index(run_label(r)) % 10)
            ax.plot([x, x], [control, y], color=colour, lw=1, alpha=0.7, zorder=2)
            ax.plot([x], [control], "_", color=colour, ms=9, mew=1.5, zorder=2)
            ax.plot([x], [y], markers[int(r["config"].get("rooms", 0))], color=colour, ms=6, zorder=3)
            train_random.append(100 * c["training"]["random"])
            held_random.append(100 * c["held_out"]["random"])
        if runs:
            ax.axvline(np.mean(train_random), color="k", ls=":", lw=1)
            ax.axhline(np.mean(held_random), color="k", ls=":", lw=1)
        ax.set(xlabel="success in its training rooms (%)", ylabel="success in the held-out rooms (%)")
        handles = [Line2D([], [], color=palette(i % 10), marker="o", lw=0)
                   for i, m in enumerate(models)]
        handles += [Line2D([], [], color="k", marker=mk, lw=0, mfc="none") for mk in markers.values()]
        names = [labels.get(m, m) for m in models] + [f"{k} rooms" for k in markers]
        handles += [Line2D([], [], color="k", ls=":"), Line2D([], [], color="k", marker="_", lw=0, ms=9)]
        names += ["random walk", "best control, held out"]
        ax.legend(handles, names, fontsize=7, loc="upper left", frameon=True)
        if title:
            ax.set_title(title)
        fig.tight_layout()
    return fig

