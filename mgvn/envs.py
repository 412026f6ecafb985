"""Goal-conditioned navigation as a gymnasium environment, single and batched.

Both read the tables of a :class:`~mgvn.scenes.graph.SceneGraph`: a step is a
table lookup, and an observation is a row of the scene's observation table,
which is held once however many environments step the scene.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .scenes.graph import ACTION_NAMES, MOVE_FORWARD, ROTATE_LEFT, ROTATE_RIGHT, SceneGraph, load_scene
from .scenes.spec import CATEGORIES

__all__ = ["NavigationEnv", "BatchedNavigation", "SceneSet", "MultiSceneNavigation", "ENV_IDS", "MAX_EPISODE_STEPS",
           "MOVE_FORWARD", "ROTATE_LEFT", "ROTATE_RIGHT", "ACTION_NAMES", "resolve_goals"]

# Sec. V: training episodes "will not terminate until the agent reaches the goal". A random walk reaches a
# goal of the largest room in about a thousand steps on average; this cap only
# keeps a stuck policy from running forever (book: How we read the paper, read-episode-cap).
MAX_EPISODE_STEPS = 5000
ENV_IDS = {c: f"mgvn/{c}-v0" for c in CATEGORIES}


def _check_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    return int(value)


def resolve_goals(scene: SceneGraph, goals: Sequence[int] | None, num_goals: int, goal_seed: int) -> np.ndarray:
    """The goal states of a task: ``goals`` checked against the candidates, or ``num_goals`` chosen."""
    if not isinstance(scene, SceneGraph):
        raise TypeError(f"scene must be a SceneGraph (from mgvn.scenes.load_scene or load_ai2thor_dump), "
                        f"got {type(scene).__name__} {scene!r:.60}")
    if goals is not None and (isinstance(goals, (str, bytes)) or not isinstance(goals, (Sequence, np.ndarray))):
        raise TypeError(f"goals must be a list of goal state ids (or None), got {type(goals).__name__} {goals!r:.60}")
    if goals is None:
        goals = scene.choose_goals(_check_int("num_goals", num_goals), _check_int("goal_seed", goal_seed))
    else:
        goals = np.asarray([_check_int("goal", g) for g in goals], dtype=np.int64)
        if len(goals) == 0:
            raise ValueError("goals must name at least one goal state")
        bad = goals[~np.isin(goals, scene.goal_candidates)]
        if len(bad):
            raise ValueError(f"{scene.name}: state(s) {bad.tolist()} are not goal candidates; allowed are the "
                             f"{len(scene.goal_candidates)} states in scene.goal_candidates (views with enough content)")
    # an imported scene may have a goal no other state leads to: no episode could start
    stuck = ~(scene.distances[:, goals] > 0).any(0)
    if stuck.any():
        raise ValueError(f"{scene.name}: goal(s) {goals[stuck].tolist()} cannot be reached from any other state")
    return goals


class NavigationEnv(gym.Env):
    """Navigate to the pose whose view is the goal image.

    ## Description
    The agent stands on a 0.5 m grid in a room and sees an 84x84 first-person
    view; it is shown the view from its goal pose and must stand there
    (Rao et al. 2021, Sec. III-A and V).

    ## Action Space
    ``Discrete(3)``: 0 MoveForward (0.5 m; a blocked move leaves the pose as it
    is), 1 RotateLeft (90 degrees), 2 RotateRight (90 degrees).

    ## Observation Space
    ``Dict(observation=Box(0, 255, (84, 84, 3), uint8), goal=Box(0, 255, (84, 84, 3), uint8))``.

    ## Rewards
    1.0 on the step that reaches the goal pose, 0 otherwise (no shaping).

    ## Episode End
    Termination when the goal pose is reached; truncation after
    ``max_episode_steps`` (default ``MAX_EPISODE_STEPS`` = 5000, set by the
    registration's ``TimeLimit``).

    ## Arguments
    ``category`` (Bathroom, Bedroom, LivingRoom, Kitchen), ``scene_seed`` (int),
    ``goals`` (goal-candidate state ids) or ``num_goals`` and ``goal_seed``
    (chosen spread over the room), or ``scene`` (a prebuilt or imported
    :class:`SceneGraph`). ``reset(options={"goal": state})`` or
    ``{"goal_index": i}`` picks the goal; otherwise it is drawn from the goal set.
    The start pose is drawn uniformly from the other states.

    ``info``: ``state``, ``goal``, ``pose`` (x, y metres, rotation degrees) and
    ``distance`` (shortest-path actions to the goal).

    ## Version History
    v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, category: str = "Bathroom", scene_seed: int = 0, goals: Sequence[int] | None = None,
                 num_goals: int = 4, goal_seed: int = 0, scene: SceneGraph | None = None,
                 render_mode: str | None = None):
        if scene is None:
            if not isinstance(category, str) or category not in CATEGORIES:
                raise ValueError(f"unknown scene category {category!r}; choose one of {', '.join(CATEGORIES)}")
            scene = load_scene(category, _check_int("scene_seed", scene_seed))
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scene = scene
        self.goals = resolve_goals(scene, goals, num_goals, goal_seed)
        self.render_mode = render_mode
        image = spaces.Box(0, 255, scene.observations.shape[1:], np.uint8)
        self.observation_space = spaces.Dict({"observation": image, "goal": image})
        self.action_space = spaces.Discrete(3)
        self.state = 0
        self.goal = int(self.goals[0])

    def _obs(self):
        o = self.scene.observations
        return {"observation": o[self.state].copy(), "goal": o[self.goal].copy()}

    def _info(self):
        return {"state": self.state, "goal": self.goal, "pose": tuple(float(v) for v in self.scene.poses[self.state]),
                "distance": int(self.scene.distances[self.state, self.goal])}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"goal", "goal_index", "start"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: 'goal', 'goal_index', 'start'")
        if "goal" in options and "goal_index" in options:
            raise ValueError("give either options['goal'] (a state id) or options['goal_index'], not both")
        if "goal" in options:
            self.goal = int(resolve_goals(self.scene, [options["goal"]], 1, 0)[0])
        elif "goal_index" in options:
            i = _check_int("goal_index", options["goal_index"])
            if not 0 <= i < len(self.goals):
                raise IndexError(f"goal_index {i} out of range: this env has {len(self.goals)} goals (0..{len(self.goals) - 1})")
            self.goal = int(self.goals[i])
        else:
            self.goal = int(self.goals[self.np_random.integers(len(self.goals))])
        if "start" in options:
            s = _check_int("start", options["start"])
            if not 0 <= s < self.scene.num_states:
                raise IndexError(f"start {s} out of range [0, {self.scene.num_states})")
            if s == self.goal:
                raise ValueError(f"start {s} is the goal {self.goal}: no episode starts on its goal; "
                                 "choose another start, or leave 'start' out to draw one")
            if self.scene.distances[s, self.goal] < 0:
                raise ValueError(f"start {s} cannot reach the goal {self.goal} in {self.scene.name}; "
                                 "choose a start in the goal's part of the scene, or leave 'start' out to draw one")
            self.state = s
        else:
            reachable = np.flatnonzero(self.scene.distances[:, self.goal] > 0)
            self.state = int(reachable[self.np_random.integers(len(reachable))])
        return self._obs(), self._info()

    def step(self, action):
        if isinstance(action, (bool, np.bool_)) or (isinstance(action, np.ndarray) and action.dtype == bool):
            raise TypeError(f"action must be an integer 0 (MoveForward), 1 (RotateLeft) or 2 (RotateRight), "
                            f"got the bool {action!r}")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (MoveForward), 1 (RotateLeft) or 2 (RotateRight), got {action!r}")
        self.state = int(self.scene.transitions[self.state, int(action)])
        terminated = self.state == self.goal
        return self._obs(), float(terminated), terminated, False, self._info()

    def render(self):
        if self.render_mode == "rgb_array":
            o = self.scene.observations
            return np.concatenate([o[self.state], np.full((o.shape[1], 4, 3), 255, np.uint8), o[self.goal]], axis=1)
        return None


def _check_actions(actions, num_envs: int) -> np.ndarray:
    """``actions`` as a ``(num_envs,)`` integer array of values 0, 1, 2, or a clear error."""
    actions = np.asarray(actions)
    if actions.dtype.kind not in "iu" or actions.shape != (num_envs,):
        raise TypeError(f"actions must be an integer array of shape ({num_envs},) with values 0, 1, 2; "
                        f"got {actions.dtype} of shape {actions.shape}")
    if actions.min() < 0 or actions.max() > 2:
        raise ValueError(f"actions must be 0 (MoveForward), 1 (RotateLeft) or 2 (RotateRight); "
                         f"got values from {actions.min()} to {actions.max()}")
    return actions


class BatchStep(NamedTuple):
    """What :meth:`BatchedNavigation.step` returns, each ``(B,)``."""

    state: np.ndarray  # after auto-reset where an episode ended
    reward: np.ndarray  # float32
    terminated: np.ndarray  # bool: the goal was reached
    truncated: np.ndarray  # bool: the step cap was hit
    goal: np.ndarray  # goal of the (possibly new) episode
    prev_goal: np.ndarray  # goal of the step just taken (differs from goal where an episode ended)


class BatchedNavigation:
    """``num_envs`` navigation episodes stepped at once by table lookup.

    Episodes that end are reset on the spot (random start, the next goal in turn:
    every environment cycles through all goals, as the paper's threads do,
    Sec. V). Observations are gathered on demand from the scene's single table:
    ``observation()`` is ``(B, 84, 84, 3) uint8``. :class:`MultiSceneNavigation` steps the
    same way in several scenes; it changes where a start is drawn (:meth:`_draw_starts`)
    and which goal comes next (:meth:`_next_goal_index`).
    """

    def __init__(self, scene: SceneGraph, goals: Sequence[int], num_envs: int, seed: int = 0,
                 max_episode_steps: int = MAX_EPISODE_STEPS):
        self.scene = scene
        self.goals = resolve_goals(scene, goals, 1, 0)
        self.num_envs = _check_int("num_envs", num_envs)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.max_episode_steps = _check_int("max_episode_steps", max_episode_steps)
        self.rng = np.random.default_rng(_check_int("seed", seed))
        self._T = np.ascontiguousarray(scene.transitions)
        self._views = scene.observations
        # a start must be able to reach its goal (imported scenes may have several components)
        self._can_start = scene.distances[:, self.goals] > 0  # (N, G) bool
        self.goal_index = np.arange(self.num_envs) % len(self.goals)
        self.goal = self.goals[self.goal_index]
        self.state = np.zeros(self.num_envs, dtype=np.int64)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._reset_where(np.ones(self.num_envs, dtype=bool))

    def _draw_starts(self, idx: np.ndarray) -> np.ndarray:
        """Random start states for the environments ``idx``, before the check that they can reach their goals."""
        return self.rng.integers(0, self.scene.num_states, size=len(idx))

    def _next_goal_index(self, done: np.ndarray) -> np.ndarray:
        """The goal slot each environment where ``done`` takes next: the next of all goals, in turn."""
        return (self.goal_index[done] + 1) % len(self.goals)

    def _reset_where(self, mask: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            return
        start = self._draw_starts(idx)
        # a start on the goal itself (an empty episode) or one that cannot reach it is redrawn
        gi = self.goal_index[idx]
        clash = ~self._can_start[start, gi]
        while clash.any():
            start[clash] = self._draw_starts(idx[clash])
            clash = ~self._can_start[start, gi]
        self.state[idx] = start
        self.steps[idx] = 0

    def observation(self) -> np.ndarray:
        return self._views[self.state]

    def goal_observation(self) -> np.ndarray:
        return self._views[self.goal]

    def step(self, actions: np.ndarray) -> BatchStep:
        """Step every environment by ``actions: (B,)`` integers in {0, 1, 2}."""
        actions = _check_actions(actions, self.num_envs)
        self.state = self._T[self.state, actions]
        self.steps += 1
        terminated = self.state == self.goal
        truncated = ~terminated & (self.steps >= self.max_episode_steps)
        reward = terminated.astype(np.float32)
        prev_goal = self.goal.copy()
        done = terminated | truncated
        if done.any():
            self.goal_index[done] = self._next_goal_index(done)
            self.goal[done] = self.goals[self.goal_index[done]]
            self._reset_where(done)
        return BatchStep(self.state.copy(), reward, terminated, truncated, self.goal.copy(), prev_goal)


class SceneSet:
    """Several scenes as one table of views, with global state ids (Sec. V-C: one agent, several scenes).

    State ``i`` of scene ``s`` has the global id ``offsets[s] + i``. The tables a learner
    reads are concatenated: ``observations (N, 84, 84, 3) uint8`` (``N`` = all scenes'
    states), ``transitions (N, 3)`` in global ids (a move never leaves its scene), and
    ``scene_of_state (N,)``. Distances stay per scene (``scenes[s].distances``): pairs
    of states of different scenes have none. ``observations`` may be given already
    concatenated (a worker rebuilds the set on a shared table this way).
    """

    def __init__(self, scenes: Sequence[SceneGraph], observations: np.ndarray | None = None):
        scenes = tuple(scenes)
        if not scenes:
            raise ValueError("a SceneSet needs at least one scene")
        bad = [type(s).__name__ for s in scenes if not isinstance(s, SceneGraph)]
        if bad:
            raise TypeError(f"scenes must be SceneGraphs (from mgvn.scenes.load_scene), got {', '.join(bad)}")
        names = [s.name for s in scenes]
        if len(set(names)) != len(names):
            raise ValueError(f"the scenes of a SceneSet must have distinct names, got {names}")
        shapes = {s.observations.shape[1:] for s in scenes}
        if len(shapes) != 1:
            raise ValueError(f"the scenes' views must have one size, got {sorted(shapes)}")
        self.scenes = scenes
        sizes = np.array([s.num_states for s in scenes], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)  # (S + 1,)
        if observations is None:
            observations = np.concatenate([np.asarray(s.observations) for s in scenes])
        if observations.shape[0] != self.offsets[-1]:
            raise ValueError(f"observations hold {observations.shape[0]} views, the scenes {self.offsets[-1]}")
        self.observations = observations
        self.transitions = np.concatenate([np.asarray(s.transitions, dtype=np.int64) + o
                                           for s, o in zip(scenes, self.offsets[:-1])])
        self.scene_of_state = np.repeat(np.arange(len(scenes)), sizes)

    @property
    def name(self) -> str:
        return "+".join(s.name for s in self.scenes)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.scenes)

    @property
    def num_scenes(self) -> int:
        return len(self.scenes)

    @property
    def num_states(self) -> int:
        return int(self.offsets[-1])

    def global_ids(self, scene: int, states) -> np.ndarray:
        """Scene ``scene``'s local state ids -> global ids."""
        return np.asarray(states, dtype=np.int64) + self.offsets[scene]

    def local_ids(self, states) -> tuple[np.ndarray, np.ndarray]:
        """Global ids -> ``(scene index, local id)``."""
        states = np.asarray(states, dtype=np.int64)
        scene = self.scene_of_state[states]
        return scene, states - self.offsets[scene]


class MultiSceneNavigation(BatchedNavigation):
    """``num_envs`` navigation episodes in several scenes, stepped at once by table lookup.

    Environment ``b`` is environment ``e = env_offset + b`` of a run (a learner of rank
    ``r`` with ``B`` environments passes ``env_offset = r * B``): it lives in scene
    ``e % S`` for good, so the scenes take turns over all environments of all learners
    and each scene gets an equal share of them, to one environment. States and goals are global ids of ``scene_set``
    (:class:`SceneSet`); ``goals`` is every scene's goals, scene after scene, and
    ``goal_index`` points into it. Each environment cycles through the goals of its own
    scene (Sec. V, as :class:`BatchedNavigation` does for one scene); an episode that
    ends is reset on the spot to a random start of the same scene that can reach the
    next goal.

    ``goals_per_scene``: one sequence of local goal ids per scene (checked against its
    goal candidates).
    """

    def __init__(self, scene_set: SceneSet, goals_per_scene: Sequence[Sequence[int]], num_envs: int, seed: int = 0,
                 max_episode_steps: int = MAX_EPISODE_STEPS, env_offset: int = 0):
        if not isinstance(scene_set, SceneSet):
            raise TypeError(f"scene_set must be a SceneSet, got {type(scene_set).__name__}")
        S = scene_set.num_scenes
        if len(goals_per_scene) != S:
            raise ValueError(f"goals_per_scene must give the goals of each of the {S} scenes, got {len(goals_per_scene)}")
        self.scene_set = scene_set
        self.num_envs = _check_int("num_envs", num_envs)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.max_episode_steps = _check_int("max_episode_steps", max_episode_steps)
        self.rng = np.random.default_rng(_check_int("seed", seed))
        local = [resolve_goals(sc, g, 1, 0) for sc, g in zip(scene_set.scenes, goals_per_scene)]
        self.goal_count = np.array([len(g) for g in local], dtype=np.int64)  # (S,)
        self.goal_first = np.concatenate([[0], np.cumsum(self.goal_count)[:-1]]).astype(np.int64)  # (S,)
        self.goals = np.concatenate([scene_set.global_ids(s, g) for s, g in enumerate(local)])  # (G,) global ids
        self.goal_scene = np.repeat(np.arange(S), self.goal_count)  # (G,)
        env = _check_int("env_offset", env_offset) + np.arange(self.num_envs)  # index among all of a run's environments
        if env[0] < 0:
            raise ValueError(f"env_offset must be >= 0, got {env_offset}")
        self.scene_of_env = env % S  # (B,)
        self._T = scene_set.transitions
        self._views = scene_set.observations
        self._sizes = np.diff(scene_set.offsets)  # (S,)
        # _can_start[state, slot]: a start from which goal `slot` can be reached (same scene, not the goal)
        self._can_start = np.zeros((scene_set.num_states, len(self.goals)), dtype=bool)
        for s, (sc, g) in enumerate(zip(scene_set.scenes, local)):  # once, at construction
            o, k = scene_set.offsets[s], self.goal_first[s]
            self._can_start[o:o + sc.num_states, k:k + len(g)] = sc.distances[:, g] > 0
        # the environments of one scene start with its goals in turn
        self.goal_index = self.goal_first[self.scene_of_env] + (env // S) % self.goal_count[self.scene_of_env]
        self.goal = self.goals[self.goal_index]
        self.state = np.zeros(self.num_envs, dtype=np.int64)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._reset_where(np.ones(self.num_envs, dtype=bool))

    def _draw_starts(self, idx: np.ndarray) -> np.ndarray:
        """A random state of each environment's own scene (global ids)."""
        scene = self.scene_of_env[idx]
        return self.scene_set.offsets[scene] + self.rng.integers(0, self._sizes[scene])

    def _next_goal_index(self, done: np.ndarray) -> np.ndarray:
        """The next goal of each environment's own scene, in turn."""
        scene = self.scene_of_env[done]
        first, count = self.goal_first[scene], self.goal_count[scene]
        return first + (self.goal_index[done] - first + 1) % count


def register_envs() -> None:
    """Register ``mgvn/<Category>-v0`` for the four categories (idempotent)."""
    for category, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="mgvn.envs:NavigationEnv", kwargs={"category": category},
                         max_episode_steps=MAX_EPISODE_STEPS)
