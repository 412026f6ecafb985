"""The budget switch: ``MGVN_BUDGET`` = ``smoke`` | ``book`` | ``full``.

Every chapter reads its sizes from :func:`current` and prints them at its top:

- ``smoke``: about a minute per chapter, a few minutes for the book (CI builds the book at this budget);
- ``book``: the default; live runs big enough to show the paper's effects, from under a minute to
  about half an hour per chapter on a 2-core laptop (the README's table has the measured times);
- ``full``: five times ``book``'s training frames per live run; not timed.

``$MGVN_BUDGET`` wins. Without it, the budget is the one saved in the file
:func:`config_path` (``python -m mgvn budget NAME`` writes it), which a kernel
started from JupyterLab reads too, whatever environment JupyterLab was started in.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

BUDGETS = ("smoke", "book", "full")
DEFAULT = "book"


@dataclasses.dataclass(frozen=True)
class Budget:
    """Sizes a chapter may spend; a chapter scales its live runs by these."""

    name: str
    eval_frames: int  # frames per policy for the episodes-per-2000-frames metric
    eval_episodes_per_goal: int  # fixed-start episodes per goal for success rate and SPL
    train_frames: int  # frames of one live training run in a chapter
    seeds: int  # seeds per live comparison
    minutes_per_chapter: float | None
    """The longest chapter at this budget on 2 cores (``benchmarks/bench_chapters.py``); None: not timed."""

    def describe(self) -> str:
        took = (f"up to about {self.minutes_per_chapter:g} min per chapter on 2 cores"
                if self.minutes_per_chapter is not None else "per chapter not timed on 2 cores")
        return (f"MGVN_BUDGET={self.name}: {self.train_frames:,} training frames per live run, "
                f"{self.seeds} seed(s), {self.eval_frames:,} evaluation frames, {took}")


_TABLE = {
    "smoke": Budget("smoke", eval_frames=4_000, eval_episodes_per_goal=5, train_frames=3_000, seeds=1,
                    minutes_per_chapter=1),  # chapter 6: 63 s, measured 17 Dec 2026 (benchmarks/results/chapters-smoke.json)
    # one seed per live run: the chapters' live runs teach, the stored grids (3-5 seeds) give the spread;
    # frames per run are kept, so a live agent learns what it did at two seeds
    "book": Budget("book", eval_frames=40_000, eval_episodes_per_goal=30, train_frames=120_000, seeds=1,
                   minutes_per_chapter=5),  # the longest, chapter 6: 238 s alone (benchmarks/results/chapters-book.json)
    "full": Budget("full", eval_frames=200_000, eval_episodes_per_goal=100, train_frames=600_000, seeds=3,
                   minutes_per_chapter=None),  # 5 times book's training frames per live run; only chapter 1 timed (README)
}


def get(name: str) -> Budget:
    if name not in _TABLE:
        raise ValueError(f"unknown budget {name!r}: MGVN_BUDGET must be one of {', '.join(BUDGETS)}")
    return _TABLE[name]


def config_path() -> Path:
    """The file holding a saved budget: ``$XDG_CONFIG_HOME/mgvn/budget`` (``~/.config/mgvn/budget``)."""
    base = os.environ.get("XDG_CONFIG_HOME", "").strip() or Path.home() / ".config"
    return Path(base) / "mgvn" / "budget"


def _normal(name: str) -> str:
    return name.strip().lower()


def source() -> str:
    """Where :func:`current` takes its budget from: ``"MGVN_BUDGET"``, the saved file's path, or ``"default"``."""
    if _normal(os.environ.get("MGVN_BUDGET", "")):
        return "MGVN_BUDGET"
    path = config_path()
    if path.is_file() and _normal(path.read_text()):
        return str(path)
    return "default"


def current() -> Budget:
    """The budget named by ``$MGVN_BUDGET``, else by the file :func:`config_path`, else ``book``."""
    name = _normal(os.environ.get("MGVN_BUDGET", ""))
    if name:
        return get(name)
    path = config_path()
    name = _normal(path.read_text()) if path.is_file() else ""
    if not name:
        return get(DEFAULT)
    try:
        return get(name)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def save(name: str | None) -> Path:
    """Save ``name`` as the budget of every later session (``None``: remove the saved one); return the file."""
    path = config_path()
    if name is None:
        path.unlink(missing_ok=True)
        return path
    get(_normal(name))  # refuse an unknown name before writing
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(_normal(name) + "\n")
    return path
