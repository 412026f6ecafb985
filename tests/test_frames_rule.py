"""The frames rule of Fig. 8 (mgvn.generalisation.frames_rule) on constructed curves and a stored pilot."""
import json
from pathlib import Path

import numpy as np
import pytest

from mgvn.generalisation.frames_rule import BLOCK_FRAMES, block_means, first_block_reaching, plateau, training_frames

W = BLOCK_FRAMES // 2000  # curve points per block


def curve_of(blocks):
    """A curve (episodes per 2000 frames) whose block means are ``blocks``."""
    return np.repeat(np.asarray(blocks, dtype=float), W)


def test_block_means_drop_a_partial_block():
    c = np.concatenate([np.full(W, 2.0), np.full(W, 4.0), np.full(W // 2, 100.0)])
    assert block_means(c).tolist() == [2.0, 4.0]
    with pytest.raises(ValueError, match="multiple of 2000"):
        block_means(c, 3000)


def test_plateau_after_take_off():
    # oracle 100: threshold 5. Flat start (gains 0, 1), take-off at block 3 (13, over 0.1 of the oracle), rising,
    # then two small gains
    p = plateau(curve_of([2, 2, 3, 13, 30, 50, 53, 54, 60]), oracle=100)
    assert p.threshold == 5.0
    assert p.takeoff_block == 3
    assert p.plateau_block == 5  # blocks 6 and 7 gain 3 and 1
    assert p.frames == 6 * BLOCK_FRAMES and p.status == "plateau"


def test_flat_start_is_not_a_plateau():
    p = plateau(curve_of([2, 2, 2, 2, 2]), oracle=100)
    assert (p.takeoff_block, p.plateau_block, p.frames, p.status) == (None, None, None, "no take-off")


def test_a_slow_steady_rise_takes_off_and_levels_by_its_score():
    # gains of 3 a block (under 5% of the oracle) from the random walk's level: take-off at 0.1 of the oracle;
    # the plateau follows at once, and F waits for 0.4 of the oracle
    c = curve_of([1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 34, 37, 40, 43])
    p = plateau(c, 100)
    assert p.takeoff_block == 3 and p.plateau_block == 3
    assert training_frames(c, 100) == (14 * BLOCK_FRAMES, "0.4 of the oracle")


def test_still_rising_needs_two_small_gains():
    # the last gain is small, but one block is not the rule's two
    p = plateau(curve_of([2, 10, 20, 30, 32]), oracle=100)
    assert p.takeoff_block == 1 and p.plateau_block is None and p.status == "still rising"
    assert plateau(curve_of([2, 10, 20, 30, 32, 33]), oracle=100).plateau_block == 3
    # a fall counts as no rise
    assert plateau(curve_of([2, 10, 20, 30, 25, 26]), oracle=100).frames == 4 * BLOCK_FRAMES


def test_plateau_refuses_bad_input():
    with pytest.raises(ValueError, match="positive"):
        plateau(curve_of([1, 2]), oracle=0)
    with pytest.raises(ValueError, match="run"):
        plateau(curve_of([1, 2]), oracle=10, run=0)


def test_the_stored_4_room_pilot_had_not_levelled_off_at_600k():
    path = Path(__file__).resolve().parents[1] / "results/pilot-fig8-learning/loopmapper-mgcl-agent" \
        / "rooms4_5goals_gen-a3c+loop+mapper_mgcl_seed20.json"
    r = json.loads(path.read_text())
    p = plateau(r["curve"][:r["frames"] // 2000], r["final_eval"]["oracle"]["episodes_per_2000_frames"])
    assert len(p.blocks) == 12 and round(p.blocks[-1], 1) == 62.9
    assert p.takeoff_block == 7  # 350-400k: 17.5, the first block at 0.1 of the oracle (174.6)
    assert p.status == "still rising"


def test_training_frames_take_the_later_of_plateau_and_target():
    # oracle 100: a pause (gains 3, 2) at 23-25, then rising again: the plateau fires at block 2, the 0.4 target later
    c = curve_of([2, 10, 20, 23, 25, 38, 45, 47, 48])
    assert plateau(c, 100).plateau_block == 2
    assert first_block_reaching(c, 100) == 6
    assert training_frames(c, 100) == (7 * BLOCK_FRAMES, "0.4 of the oracle")
    # a plateau above the target: the plateau decides
    c = curve_of([2, 20, 45, 60, 62, 63])
    assert training_frames(c, 100) == (4 * BLOCK_FRAMES, "plateau")
    # a level below the target, or none yet: no F, and why
    assert training_frames(curve_of([2, 10, 20, 21, 22]), 100) == (None, "plateau at 150,000 frames below 0.4 of the oracle")
    assert training_frames(curve_of([2, 10, 20, 30]), 100) == (None, "no plateau yet (still rising)")
