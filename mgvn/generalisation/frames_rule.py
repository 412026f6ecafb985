"""How many frames a Fig. 8 room count trains: where its pilot's training-room score stops rising.

A model's held-out success says nothing about C8 until the model has learned its training
rooms, so the frames of each room count ``k`` are set by learning, not by a budget: a pilot
of the best model (seeds outside the grid's) trains until its training-room score levels off,
and every model of ``k`` rooms then trains that many frames, ``F(k)``.

The score is the training curve (episodes per 2000 frames over all targets) averaged over
blocks of :data:`BLOCK_FRAMES`. With ``threshold = PLATEAU_FRACTION * oracle`` (the
shortest-path policy's score in the same rooms) and ``gain_i = block_i - block_{i-1}``:

- **take-off** is the first block whose score reaches :data:`TAKEOFF_FRACTION` of the oracle's: the
  score has left the random walk's level (about 0.01 of the oracle's);
- the **plateau** is the first block at or after take-off after which :data:`PLATEAU_BLOCKS`
  blocks in a row each gain less than ``threshold``;
- the **target** is the first block whose score reaches :data:`TARGET_FRACTION` of the oracle;
- ``F(k)`` (:func:`training_frames`) is the frames at the end of whichever of the two comes later.

A curve that never took off has no plateau (its first blocks gain little because nothing is
learned yet, which is not a level reached); one whose last blocks are still rising has none yet.
Take-off was first the first block to *gain* 5% of the oracle; the 8-room pilot rose by 2-5% a
block from the random walk's level to 0.2 of the oracle and so never took off by that reading,
which left its plateau, and F, undefined however long it trained.
The target is there because a pause is not a plateau: on the 4-room pilot with 64 environments
two blocks gained 6.8 and 6.2 (under 5% of the oracle, 8.8) at 0.23-0.30 of the oracle, and the
next gained 13.0. A comparison of Fig. 8 needs models at 0.3 of the oracle in their training
rooms (:data:`mgvn.claims.FIG8_LEARNED_FRACTION`); the pilot is one seed of the best model, so it
is asked for 0.4, a margin for the grid's other seeds.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

WINDOW_FRAMES = 2000
"""Frames per point of a stored training curve (:func:`mgvn.runs.record_episodes`)."""
BLOCK_FRAMES = 50_000
PLATEAU_FRACTION = 0.05
TAKEOFF_FRACTION = 0.1
PLATEAU_BLOCKS = 2
TARGET_FRACTION = 0.4


@dataclasses.dataclass(frozen=True)
class Plateau:
    """What :func:`plateau` found in one curve; block indices count from 0 (frames ``0 .. BLOCK_FRAMES``)."""

    blocks: tuple[float, ...]
    """The score averaged over each whole block."""
    threshold: float
    """The gain per block below which the score counts as level (episodes per 2000 frames)."""
    takeoff_block: int | None
    plateau_block: int | None

    @property
    def frames(self) -> int | None:
        """``F``: the frames at the end of the plateau block (None: no plateau in this curve)."""
        return None if self.plateau_block is None else (self.plateau_block + 1) * BLOCK_FRAMES

    @property
    def status(self) -> str:
        """``plateau``, ``still rising`` (took off, no level yet) or ``no take-off``."""
        if self.plateau_block is not None:
            return "plateau"
        return "still rising" if self.takeoff_block is not None else "no take-off"


def block_means(curve: Sequence[float], block_frames: int = BLOCK_FRAMES) -> np.ndarray:
    """``curve`` (episodes per 2000-frame window) averaged over each whole block of ``block_frames``; a last,
    partly filled block is left out."""
    per = block_frames // WINDOW_FRAMES
    if block_frames % WINDOW_FRAMES or per < 1:
        raise ValueError(f"block_frames must be a positive multiple of {WINDOW_FRAMES}, got {block_frames}")
    c = np.asarray(curve, dtype=float)
    n = len(c) // per
    return c[:n * per].reshape(n, per).mean(1)


def plateau(curve: Sequence[float], oracle: float, fraction: float = PLATEAU_FRACTION,
            run: int = PLATEAU_BLOCKS) -> Plateau:
    """The take-off and plateau of a training curve (see the module docstring); ``oracle`` in the curve's units."""
    if not oracle > 0:
        raise ValueError(f"the oracle's score must be positive, got {oracle!r}")
    if isinstance(run, bool) or not isinstance(run, int) or run < 1:
        raise ValueError(f"run must be a positive integer, got {run!r}")
    blocks = block_means(curve)
    threshold = fraction * oracle
    gains = np.diff(blocks)  # gains[i - 1] = blocks[i] - blocks[i - 1]
    above = np.flatnonzero(blocks >= TAKEOFF_FRACTION * oracle)
    takeoff = int(above[0]) if len(above) else None
    level = None
    if takeoff is not None:
        for j in range(takeoff, len(blocks) - run):
            if np.all(gains[j:j + run] < threshold):  # blocks j+1 .. j+run each gain less than the threshold
                level = j
                break
    return Plateau(tuple(float(b) for b in blocks), float(threshold), takeoff, level)


def first_block_reaching(curve: Sequence[float], oracle: float, fraction: float = TARGET_FRACTION) -> int | None:
    """The first whole block whose mean score is ``fraction`` of ``oracle`` or more (None: none is)."""
    hit = np.flatnonzero(block_means(curve) >= fraction * oracle)
    return int(hit[0]) if len(hit) else None


def training_frames(curve: Sequence[float], oracle: float) -> tuple[int | None, str]:
    """``F``, the frames a room count trains by the pilot's curve, and why: ``(frames, reason)``.

    ``frames`` is the end of the later of the plateau (:func:`plateau`) and the first block at
    :data:`TARGET_FRACTION` of the oracle (:func:`first_block_reaching`); None while either is missing,
    with ``reason`` saying which (the pilot must then run longer).
    """
    p = plateau(curve, oracle)
    reach = first_block_reaching(curve, oracle)
    if p.plateau_block is None:
        return None, f"no plateau yet ({p.status})"
    if reach is None:
        return None, f"plateau at {p.frames:,} frames below {TARGET_FRACTION:g} of the oracle"
    block = max(p.plateau_block, reach)
    why = "plateau" if p.plateau_block >= reach else f"{TARGET_FRACTION:g} of the oracle"
    return (block + 1) * BLOCK_FRAMES, why
