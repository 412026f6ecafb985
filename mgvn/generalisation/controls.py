"""Controls for Fig. 8's test: what a trained policy's success must exceed before it counts as generalisation.

Fig. 8's metric (:func:`~.train.held_out_success`) is the success rate of episodes from seeded
random starts to each room's targets, capped at :data:`~.train.TEST_MAX_STEPS` actions. A
policy can beat the uniform random walk there without using the target at all: a walk that
goes forward more often than it turns covers a room faster (a forward-biased walk on the seed-0
rooms succeeds 19.3% against the uniform walk's 17.0% at the 150-action cap). So beside the
trained policy's held-out success, :func:`evaluate_controls` measures, on the very same
episodes (starts, targets, cap, policy sampling):

``policy``
    the trained policy (sampling, as the claims read it; or greedy);
``random``
    the uniform random walk;
``shuffled_targets``
    the same trained policy, each episode shown the features of another of the room's targets
    (a derangement: never its own), while the episode still ends only at its own target: what
    the policy scores from everything but the target;
``action_frequency_walk``
    a goal-blind walk drawing each action independently with the trained policy's own action
    frequencies, measured on the same episodes of the same room (:class:`FrequencyWalk`): what
    the policy's action bias alone scores;
``oracle``
    the shortest-path policy (the ceiling),

in the training rooms (under the test protocol, not the training metric) and in the held-out
rooms. ``excess`` is the policy's success minus the best of the three goal-blind or
goal-shuffled controls: only that much of a "gain" can be the target's doing.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import torch

from ..evaluation import EpisodeStats, RandomPolicy, ShortestPathPolicy, sample_rows
from ..scenes.graph import SceneGraph

__all__ = ["CONTROLS", "FrequencyWalk", "run_test_episodes", "shuffled_targets", "evaluate_room_controls",
           "evaluate_controls"]

CONTROLS = ("random", "shuffled_targets", "action_frequency_walk")
"""The controls whose best success the policy's must exceed (``excess``)."""

LN3 = float(np.log(3.0))


class FrequencyWalk:
    """A goal-blind walk: every action drawn independently with probabilities ``freqs`` (3,), whatever the state."""

    def __init__(self, freqs: Sequence[float]):
        p = np.asarray(freqs, dtype=np.float64)
        if p.shape != (3,) or (p < 0).any() or not p.sum() > 0:
            raise ValueError(f"freqs must be 3 non-negative numbers with a positive sum, got {freqs!r}")
        self.freqs = p / p.sum()

    def reset(self, mask: np.ndarray) -> None:
        pass

    def act(self, states: np.ndarray, goals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return sample_rows(np.tile(self.freqs, (len(states), 1)), rng)

    def action_probs(self, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return np.tile(self.freqs, (len(states), 1))


def _entropy(logits: torch.Tensor) -> np.ndarray:
    logp = torch.log_softmax(logits.float(), -1)
    return (-(logp.exp() * logp).sum(-1)).numpy().astype(np.float64)


def run_test_episodes(scene: SceneGraph, policy, goals: Sequence[int], episodes_per_goal: int, max_steps: int,
                      seed: int, shown_goals: np.ndarray | None = None) -> tuple[EpisodeStats, dict]:
    """:func:`mgvn.evaluation.evaluate_episodes` (the same starts, draws and outcome), recording the actions taken.

    ``shown_goals: (E,)``: the target each episode's policy is shown (default: its own); the
    episode still succeeds only on its own target. Returns the episodes' outcome and
    ``{"action_counts": (3,) actions taken while episodes ran, "entropy": mean policy entropy over
    those steps (nats; None unless the policy keeps its last logits as ``last_logits``)}``.
    """
    rng = np.random.default_rng(seed)
    goals = np.repeat(np.asarray(goals, dtype=np.int64), episodes_per_goal)
    shown = goals if shown_goals is None else np.asarray(shown_goals, dtype=np.int64)
    if shown.shape != goals.shape:
        raise ValueError(f"shown_goals must have one target per episode ({len(goals)}), got shape {shown.shape}")
    reach = scene.distances[:, goals] > 0  # as evaluate_episodes: starts that are not the goal and can reach it
    start = np.array([rng.choice(np.flatnonzero(reach[:, e])) for e in range(len(goals))])
    shortest = scene.distances[start, goals].astype(np.int64)
    state = start.copy()
    done = np.zeros(len(goals), dtype=bool)
    length = np.zeros(len(goals), dtype=np.int64)
    counts = np.zeros(3, dtype=np.int64)
    records = hasattr(policy, "last_logits")  # a policy that keeps its last step's logits (FeaturePolicy)
    ent_sum, ent_n = 0.0, 0
    policy.reset(np.ones(len(goals), dtype=bool))
    for _ in range(max_steps):
        if records:
            policy.last_logits = None
        a = np.asarray(policy.act(state, shown, rng))
        active = ~done
        counts += np.bincount(a[active], minlength=3)[:3]
        if records and policy.last_logits is not None:
            h = _entropy(policy.last_logits)
            ent_sum += float(h[active].sum())
            ent_n += int(active.sum())
        state = np.where(done, state, scene.transitions[state, a])
        length += ~done
        done |= state == goals
        if done.all():
            break
    return (EpisodeStats(goals, start, done, length, shortest),
            {"action_counts": counts, "entropy": ent_sum / ent_n if ent_n else None})


def shuffled_targets(goals: Sequence[int], episodes_per_goal: int, seed: int) -> np.ndarray:
    """``(E,)``: for each test episode (``goals`` repeated ``episodes_per_goal`` times, as the test lays them
    out) another of the room's targets, drawn uniformly among the others: a derangement of the targets,
    so no episode is shown its own."""
    targets = np.asarray(goals, dtype=np.int64)
    if len(np.unique(targets)) < 2:
        raise ValueError("shuffled targets need at least two distinct targets in a room")
    if len(np.unique(targets)) != len(targets):
        raise ValueError(f"a room's targets must be distinct, got {targets.tolist()}")
    k = np.repeat(np.arange(len(targets)), episodes_per_goal)
    offset = np.random.default_rng(seed).integers(1, len(targets), size=len(k))
    return targets[(k + offset) % len(targets)]


def _rate(stats: EpisodeStats) -> float:
    return float(stats.success_rate)


def evaluate_room_controls(scene: SceneGraph, make_policy: Callable[[SceneGraph], object], goals: Sequence[int],
                           episodes_per_goal: int, max_steps: int, seed: int) -> dict:
    """The policy and every control (module docstring) on one room's test episodes: success rates and more.

    ``make_policy(scene)`` gives a fresh policy (:mod:`mgvn.evaluation`'s interface) for each run.
    """
    pol_stats, pol_rec = run_test_episodes(scene, make_policy(scene), goals, episodes_per_goal, max_steps, seed)
    counts = pol_rec["action_counts"]
    freqs = counts / counts.sum() if counts.sum() else np.full(3, 1 / 3)
    shown = shuffled_targets(goals, episodes_per_goal, seed + 1)
    shuf_stats, shuf_rec = run_test_episodes(scene, make_policy(scene), goals, episodes_per_goal, max_steps, seed,
                                             shown_goals=shown)
    out = {"policy": _rate(pol_stats), "shuffled_targets": _rate(shuf_stats)}
    for name, pol in (("random", RandomPolicy()), ("action_frequency_walk", FrequencyWalk(freqs)),
                      ("oracle", ShortestPathPolicy(scene))):
        out[name] = _rate(run_test_episodes(scene, pol, goals, episodes_per_goal, max_steps, seed)[0])
    out["action_frequencies"] = [float(x) for x in freqs]
    out["policy_entropy"] = pol_rec["entropy"]
    out["shuffled_targets_entropy"] = shuf_rec["entropy"]
    out["episodes"] = int(len(pol_stats.success))
    return out


def _summary(per_room: dict) -> dict:
    keys = ("policy", "random", "shuffled_targets", "action_frequency_walk", "oracle")
    s = {k: float(np.mean([r[k] for r in per_room.values()])) for k in keys}
    ent = [r["policy_entropy"] for r in per_room.values() if r["policy_entropy"] is not None]
    s["policy_entropy"] = float(np.mean(ent)) if ent else None
    s["policy_entropy_of_ln3"] = float(np.mean(ent)) / LN3 if ent else None
    s["best_control"] = max(CONTROLS, key=lambda k: s[k])
    s["excess"] = s["policy"] - s[s["best_control"]]
    s["episodes"] = int(sum(r["episodes"] for r in per_room.values()))
    return {**s, "per_room": per_room}


def evaluate_controls(policy, training_rooms: Sequence, held_out_rooms: Sequence | None = None,
                      num_goals: int | None = None, goal_seed: int = 0, episodes_per_goal: int = 20,
                      max_steps: int | None = None, seed: int = 12345, greedy: bool = False,
                      goals: dict | None = None) -> dict:
    """Fig. 8's test with its controls, in the training rooms and the held-out rooms; a JSON-able dict.

    ``policy``: a trained :class:`~.net.GeneralisationNet` (acted through
    :class:`~.train.FeaturePolicy`, sampling unless ``greedy``), or a callable ``room -> policy``.
    ``training_rooms``, ``held_out_rooms`` (default :func:`~.train.held_out_rooms`): room names
    (``"Kitchen-0"``) or :class:`SceneGraph` s. Each room's targets are
    :func:`~.train.room_goals` (``num_goals``, ``goal_seed``) unless ``goals`` maps its name to
    them. The episodes, cap and seed default to :func:`~.train.held_out_success`'s, so
    ``held_out["policy"]`` is its ``sampling`` (or ``greedy``) rate and ``held_out["random"]`` its
    ``random`` one.

    Returns ``{"protocol": {...}, "training": S, "held_out": S}`` where ``S`` holds the mean over
    rooms of ``policy``, ``random``, ``shuffled_targets``, ``action_frequency_walk``, ``oracle``
    (success rates), ``policy_entropy`` (nats, over the policy's steps), ``best_control``,
    ``excess`` (policy minus the best control) and ``per_room`` (the same per room, with the
    measured ``action_frequencies``).
    """
    from . import train as gtrain

    num_goals = gtrain.GOALS_PER_ROOM if num_goals is None else int(num_goals)
    max_steps = gtrain.TEST_MAX_STEPS if max_steps is None else int(max_steps)
    if callable(policy) and not isinstance(policy, torch.nn.Module):
        make_policy = policy
        kind = "callable"
    else:
        net = policy

        def make_policy(scene):
            return gtrain.FeaturePolicy(net, scene, greedy)
        kind = "greedy" if greedy else "sampling"
    held = gtrain.held_out_rooms() if held_out_rooms is None else held_out_rooms

    def one_set(rooms):
        per = {}
        for r in rooms:
            scene = gtrain.load_room(r) if isinstance(r, str) else r
            g = goals[scene.name] if goals is not None and scene.name in goals else \
                gtrain.room_goals(scene, num_goals, goal_seed)
            per[scene.name] = evaluate_room_controls(scene, make_policy, g, episodes_per_goal, max_steps, seed)
        return _summary(per)

    protocol = {"policy": kind, "max_steps": max_steps, "episodes_per_goal": int(episodes_per_goal),
                "num_goals": num_goals, "goal_seed": int(goal_seed), "seed": int(seed),
                "shuffled_targets_seed": int(seed) + 1, "controls": list(CONTROLS)}
    return {"protocol": protocol, "training": one_set(training_rooms), "held_out": one_set(held)}


CONTROL_LABELS = {"random": "random walk", "shuffled_targets": "shown another target",
                  "action_frequency_walk": "walk with its action frequencies"}


def controls_table(result: dict) -> str:
    """:func:`evaluate_controls`'s result as a Markdown table: one row for the training rooms, one for the held-out
    rooms; success rates of the policy, each control and the oracle, the policy's entropy over ln 3, and its
    excess over the best control (in points)."""
    head = ("| rooms | policy | " + " | ".join(CONTROL_LABELS[k] for k in CONTROLS)
            + " | oracle | entropy / ln 3 | above the best control |\n|---|" + "---|" * (len(CONTROLS) + 4))
    rows = []
    for part, name in (("training", "training"), ("held_out", "held out")):
        s = result[part]
        ent = "n/a" if s.get("policy_entropy_of_ln3") is None else f"{s['policy_entropy_of_ln3']:.3f}"
        rows.append(f"| {name} ({len(s['per_room'])}) | {s['policy']:.1%} | "
                    + " | ".join(f"{s[k]:.1%}" for k in CONTROLS)
                    + f" | {s['oracle']:.0%} | {ent} | {100 * s['excess']:+.1f} |")
    p = result["protocol"]
    return (head + "\n" + "\n".join(rows) + f"\n\n*{p['episodes_per_goal']} episodes per target from seeded "
            f"random starts, at most {p['max_steps']} actions, the policy {p['policy']}.*")
