"""What a run will take of the machine, estimated before it starts.

The command line refuses a size whose memory estimate exceeds the machine's
(total RAM, or a smaller cgroup limit), and more learner processes than
``MAX_WORKERS_PER_CORE`` per core, before any work is done.

The estimate counts, per learner process, the process itself (Python, torch,
the network, its copy and the shared optimiser state) and, per environment,
what one rollout keeps for backpropagation: for each of ``t_max`` steps the
encoder's float input and its conv/ReLU outputs, the features, LSTM gates and
heads; plus the LSTM state, the gathered views and the rollout's arrays.
Measured on one learner (``invdm+mgcl``, 4 goals): about 1.0 MB more per
environment; the estimate below gives 1.0 MB at ``t_max = 5``.
"""

from __future__ import annotations

import os
from pathlib import Path

VIEW_BYTES = 84 * 84 * 3  # one uint8 observation
PROCESS_BYTES = 300 * 2 ** 20  # one learner process, measured: ~250 MB after imports, ~300 MB with its networks
MAX_WORKERS_PER_CORE = 4  # more learner processes per core only slow each other down
# About how many states a generated room of each category has; unknown scenes count as the largest.
CATEGORY_STATES = {"Bathroom": 200, "Bedroom": 450, "LivingRoom": 520, "Kitchen": 750}
_DEFAULT_STATES = 1000


def step_bytes_per_env() -> int:
    """Activations one environment's step keeps for backpropagation (float32)."""
    conv_in = VIEW_BYTES * 4  # the view as float, kept for conv1's weight gradient
    conv1 = 16 * 20 * 20 * 4 * 2  # conv1 output and its ReLU
    conv2 = 32 * 9 * 9 * 4 * 2
    features = 256 * 4 * 8  # f_s, fc pre-activation, h_a, LSTM h and c, head inputs
    lstm_gates = 4 * 256 * 4 * 2
    return conv_in + conv1 + conv2 + features + lstm_gates


def env_bytes(t_max: int = 5) -> int:
    """Memory of one environment of a learner, for rollouts of ``t_max`` steps."""
    transient = VIEW_BYTES * 5  # the gathered views and their float copy before scaling
    lstm_state = 2 * 256 * 4
    env_arrays = 4 * 8  # state, steps, goal index, goal (int64)
    rollout_arrays = t_max * (8 + 4 + 1 + 8 + 8)  # actions, rewards, dones, next states, goals
    return t_max * step_bytes_per_env() + transient + lstm_state + env_arrays + rollout_arrays


def scene_bytes(num_states: int) -> int:
    """A scene's observation table plus one learner's copy of its other tables."""
    n = num_states
    return n * VIEW_BYTES + n * n * (4 + 1) + n * 3 * (4 + 8) + n * 64


def training_bytes(cfg, num_states: int | None = None) -> int:
    """Estimated peak memory of ``mgvn.a3c.train(cfg)``, its process and its learners together."""
    # several scenes (A3CConfig.scenes) are one table of all their states
    n = num_states or sum(CATEGORY_STATES.get(s, _DEFAULT_STATES) for s in (getattr(cfg, "scenes", None) or (cfg.scene,)))
    learners = cfg.num_workers
    processes = 1 if learners == 1 else 1 + learners  # the synchronous learner runs in-process
    per_learner = cfg.envs_per_worker * env_bytes(cfg.t_max) + n * n * 5 + n * 36
    curve = (cfg.total_frames // 2000 + 1) * 64  # one count per 2000 frames: list, checkpoint and JSON
    inputs = n * VIEW_BYTES * 4  # the encoder's float input for every view, shared by the learners
    return processes * PROCESS_BYTES + learners * per_learner + n * VIEW_BYTES + inputs + curve


def evaluation_bytes(frames: int, episodes: int, num_states: int) -> int:
    """Estimated peak memory of an evaluation of ``frames`` frames and ``episodes`` side-by-side episodes."""
    per_episode = step_bytes_per_env() + VIEW_BYTES * 5 + num_states + 64  # forward pass, start draw
    return PROCESS_BYTES + frames * 2 + episodes * per_episode + num_states * VIEW_BYTES * 5  # uint8 and float tables


def machine_memory() -> int:
    """Bytes of memory this process may use: total RAM, or a smaller cgroup (container) limit."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 0
    if total <= 0:
        try:
            line = next(x for x in Path("/proc/meminfo").read_text().splitlines() if x.startswith("MemTotal:"))
            total = int(line.split()[1]) * 1024
        except (OSError, StopIteration, ValueError):
            total = 1 << 62  # unknown: refuse nothing
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            v = Path(limit_file).read_text().strip()
        except OSError:
            continue
        if v.isdigit():
            total = min(total, int(v))
    return total


def human_bytes(n: float) -> str:
    """``1.5 GiB``-style size."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"


def check_memory(needed: int, what: str, advice: str) -> None:
    """``ValueError`` when ``needed`` bytes exceed the machine's memory."""
    limit = machine_memory()
    if needed > limit:
        raise ValueError(f"{what} needs about {human_bytes(needed)} of memory (estimate), more than this "
                         f"machine's {human_bytes(limit)}; {advice}")


def check_training(cfg, parallel: int = 1, num_states: int | None = None) -> list[str]:
    """Refuse a run (``parallel`` of them at once) the machine cannot hold; return warnings.

    ``ValueError`` when the memory estimate exceeds the machine's or the learner
    processes exceed ``MAX_WORKERS_PER_CORE`` per core; a warning when they
    exceed the cores.
    """
    cores = os.cpu_count() or 1
    learners = cfg.num_workers * parallel
    runs = f"{parallel} runs of " if parallel > 1 else ""
    if learners > MAX_WORKERS_PER_CORE * cores:
        raise ValueError(f"{runs}{cfg.num_workers} workers make {learners} learner processes on {cores} cores; "
                         f"at most {MAX_WORKERS_PER_CORE} per core ({MAX_WORKERS_PER_CORE * cores}) are allowed")
    check_memory(parallel * training_bytes(cfg, num_states),
                 f"{runs}{cfg.num_workers} worker(s) x {cfg.envs_per_worker} environments, {cfg.total_frames} frames",
                 "use fewer environments per worker, workers or runs at once")
    if learners > cores:
        return [f"{learners} learner processes on {cores} cores: they will share the cores and run slower"]
    return []
