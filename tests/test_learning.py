"""It learns: A3C on a tiny room goes from random level to most of the optimum.

Budget (stated in the README): the 48-state ``small_room(4, 3)`` with 2 goals, plain
A3C with 16 environments in total; 100,000 frames for the synchronous learner
(1 x 16 environments). The two asynchronous workers (2 x 8) train 120,000 frames and,
if the policy is not yet past the threshold, resume from their checkpoint to 240,000.
Measured on this 2-core machine over 150,000-frame runs: the synchronous learner
(seed 0) left the random level (~18 episodes per 2000 frames) at ~35k frames and its
greedy policy scored 371 of the oracle's ~395; the asynchronous A3C took off at 30-50k
frames in each of three seeds, with greedy policies scoring 392-395. Asynchronous
updates are not reproducible (the workers' interleaving depends on the machine's
timing): one 120,000-frame run on another machine scored 179 of the 395, past random
(18) but under the threshold (197), hence the second stage. (Under PyTorch's default
initialisation, before the orthogonal one, asynchronous take-off varied from ~70k
frames to not within 200k.)
"""

import dataclasses

import pytest

from mgvn.a3c import A3CConfig, NetworkPolicy, train
from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_frames
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room

FRAMES = 100_000


@pytest.fixture(scope="module")
def room():
    return build_graph(small_room(4, 3, 0))


def _scores(result, room):
    """(start of the run, best trained policy, random, oracle), in episodes per 2000 frames."""
    goals = result.goals
    random = evaluate_frames(room, RandomPolicy(), goals, 20_000)
    oracle = evaluate_frames(room, ShortestPathPolicy(room), goals, 20_000)
    start = result.curve[:5].mean()
    learned = max(evaluate_frames(room, NetworkPolicy(result.net, room, greedy), goals, 20_000)
                  for greedy in (True, False))
    return start, learned, random, oracle


def _check_learned(result, room):
    start, learned, random, oracle = _scores(result, room)
    assert start < 2 * random, f"the run should start at random level: {start:.1f} vs random {random:.1f}"
    assert learned > 0.5 * oracle, (f"trained policy {learned:.1f} episodes/2000 frames, needs more than half "
                                    f"the oracle's {oracle:.1f} (random {random:.1f}) after {result.frames} frames")


BASE = A3CConfig(scene="Small", num_goals=2, method="a3c", total_frames=FRAMES, checkpoint_every=10 ** 9, seed=0)


@pytest.mark.learning
def test_synchronous_learner_learns_the_tiny_task(room):
    r = train(dataclasses.replace(BASE, num_workers=1, envs_per_worker=16), scene=room, progress=False)
    _check_learned(r, room)


ASYNC_STAGES = (120_000, 240_000)  # frames: the second stage resumes the first's checkpoint


@pytest.mark.learning
def test_asynchronous_a3c_learns_the_tiny_task(room, tmp_path):
    ckpt = tmp_path / "async.pt"
    for total in ASYNC_STAGES:
        cfg = dataclasses.replace(BASE, num_workers=2, envs_per_worker=8, total_frames=total)
        r = train(cfg, checkpoint=ckpt, scene=room, progress=False)
        assert r.frames >= total
        _, learned, _, oracle = _scores(r, room)
        if learned > 0.5 * oracle:
            break
    _check_learned(r, room)
