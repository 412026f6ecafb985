"""Running grids of training runs: claims, run identity, executors (local processes, Ray).

An output folder ``<out>`` holds the whole state of a grid; there is no database:

- ``<out>/<run>.json``: the result of a finished run;
- ``<out>/checkpoints/<run>.pt`` while it trains, ``<run>.final.pt`` once it has finished;
- ``<out>/claims/<run>.<g>.claim``: generation ``g`` of the run's claim (its owner: host,
  pid, process start, boot id, start time, a random token; and the run's identity), and
  ``<run>.<g>.released`` once that owner let go of it (finished, failed or interrupted);
- ``<out>/events/<host>.<pid>.<token>.jsonl``: each process's own append-only log of what
  it did to which run (``claim``, ``takeover``, ``start``, ``finish``, ``skip``, ``busy``,
  ``lost``, ``fail``); :func:`read_events` merges them.

**Claims.** A run is trained only by the process that created its current claim
generation with ``os.open(path, O_CREAT | O_EXCL)``. That exclusive create is the one
primitive the mutual exclusion relies on: it is atomic on local file systems and on NFS
v3 and later (the server checks and creates in one operation), unlike ``fcntl``/``flock``
locks, which NFS clients implement unreliably. A claim is live while its owner's
background thread refreshes its modification time (``os.utime``, every
:data:`HEARTBEAT_S` seconds). A claim is dead when it was released, when its owner ran on
this host and that process is gone (or the host rebooted since), or else when its
heartbeat is older than :data:`STALE_AFTER_S` seconds (hosts' clocks must agree to well
within that, e.g. by NTP). Taking over a dead claim generation ``g`` means creating
generation ``g + 1``, with the same exclusive create: of any number of runners that find
``g`` dead at once, exactly one wins, and no claim file is ever renamed or deleted, so a
runner can never remove a claim that another runner created after it looked (no
check-then-delete race). A superseded owner notices the newer generation at its next
heartbeat and abandons the run (``lost``) without writing a result.

**Other files.** Results and checkpoints are written to a temporary name unique to their
writer (host, pid, a random or object id) and moved into place with ``os.replace``, atomic
within a directory on local file systems and NFS: a file is complete or absent, and two
writers never share a temporary file. Each process appends only to its own event log, since
``O_APPEND`` is not atomic across NFS clients.

**Identity.** A run's name (:func:`run_name`) says only scene, goals, method and seed. A
result also records the hash of everything that determines it (:func:`run_identity`),
and a run is skipped only when the stored identity equals the one asked for; otherwise
:class:`RunConflictError`, raised for the whole grid before anything trains.

**Learners.** A run is a config dataclass of any registered learner; the runner never looks
inside the algorithm. A :class:`LearnerSpec` names the learner, its config type and methods,
its ``train`` function and the policy its trained network acts as; :data:`LEARNERS` holds
them (A3C, DQN). A new learner plugs in by

1. a frozen config dataclass with every field defaulted and at least ``scene``, ``scenes``
   (``None`` for one scene), ``scene_seed``, ``num_goals``, ``method``, ``seed``,
   ``total_frames``, ``checkpoint_every``, ``threads_per_worker``, and ``num_workers`` and
   ``multibranch`` (fields or properties); its ``method`` names are its own;
2. ``train(cfg, checkpoint=None, progress=True, scene=None, callback=None) ->``
   :class:`mgvn.runs.TrainResult`, resuming from ``checkpoint`` (a :func:`mgvn.runs.save_checkpoint`
   file holding at least ``model``, ``config``, ``frames``) and calling
   ``callback(frames, stats, net)`` after each update;
3. a policy factory ``policy(net, scene, greedy, branch)`` (see :mod:`mgvn.evaluation`);
4. ``register_learner(LearnerSpec(...))``, with ``unused_fields`` dropping from a run's identity
   the fields that change nothing for it.

A result file records its learner's name (``"learner"``); results written before it did are A3C's.

**Several runners on one folder** split the work: each takes the next run nobody holds,
moves on past runs claimed by a live owner, and when nothing is left waits for those (taking
over any whose owner dies). All of them end with every result present and exit normally.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import datetime as dt
import hashlib
import json
import multiprocessing
import os
import platform
import shutil
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from . import a3c
from .a3c import INVDM_ONLY_FIELDS, TRAINER_METHODS, A3CConfig
from .diagnostics import feature_health
from .evaluation import NetworkPolicy, RandomPolicy, ShortestPathPolicy, evaluate_episodes, evaluate_frames
from .runs import (_COMMIT_AT_IMPORT, ResultFileError, _git_state, finite, load_checkpoint, provenance,  # noqa: F401
                   read_result, unique_tmp, write_json_atomic)
from .scenes.graph import load_scene

HEARTBEAT_S = 10.0
"""Seconds between refreshes of a live claim."""
STALE_AFTER_S = 120.0
"""A claim of another host whose heartbeat is older than this is dead (a dozen missed heartbeats)."""
POLL_S = 2.0
"""Seconds between looks at runs that other runners hold."""
DEFAULT_EVAL_FRAMES = 20_000
DEFAULT_EVAL_EPISODES_PER_GOAL = 20

# A3CConfig fields that do not determine a run's result, left out of its identity.
IDENTITY_EXCLUDED = {
    "checkpoint_every": "when checkpoints are written; a resumed synchronous run is bit-identical to an uninterrupted one",
    "threads_per_worker": "torch threads per learner: speed only; executors set it to fit the cores they give a run",
}


# ------------------------------------------------------------------ learners

@dataclasses.dataclass(frozen=True)
class LearnerSpec:
    """How the runner trains, identifies and evaluates the runs of one learner (see the module docstring)."""

    name: str
    """The learner's name, written into every result (``"learner"``)."""
    config_type: type
    """Its frozen config dataclass."""
    methods: tuple[str, ...]
    """The values of ``config.method`` it trains (disjoint from every other learner's)."""
    train: Callable
    """``train(cfg, checkpoint=, progress=, callback=) -> TrainResult``."""
    policy: Callable
    """``policy(net, scene, greedy, branch) -> policy``: the trained network acting greedily or not."""
    unused_fields: Callable[[dict], dict] = lambda identity: identity  # noqa: E731
    """The identity without the fields that change nothing for it."""
    legacy_fields: Callable[[dict, dict], dict] | None = None
    """``(stored config, payload) -> config``: the values of fields that older results lack."""
    health: Callable | None = None
    """``health(net, observations, goals, branch) -> dict`` written as ``feature_health``, or None."""
    network: Callable | None = None
    """``network(cfg) -> nn.Module``: an untrained network of the run's shape, to load a checkpoint's ``model`` into."""
    name_of: Callable | None = None
    """``name_of(cfg) -> str``: the run's name, for a learner whose runs are not named by scene (default: :func:`run_name`'s)."""
    held_out: Callable | None = None
    """``held_out(result: TrainResult) -> dict`` written as ``held_out_eval``: the trained agent where it never
    trained (Fig. 8's test rooms), beside the evaluation in its training scenes; or None."""


LEARNERS: dict[str, LearnerSpec] = {}
"""Every registered learner by name."""


def register_learner(spec: LearnerSpec) -> LearnerSpec:
    """Add (or replace) a learner; its methods must not be another learner's."""
    taken = {m: other.name for other in LEARNERS.values() if other.name != spec.name for m in other.methods}
    clash = sorted(set(spec.methods) & set(taken))
    if clash:
        raise ValueError(f"method(s) {clash} already belong to learner {taken[clash[0]]!r}")
    LEARNERS[spec.name] = spec
    return spec


def learner_for(cfg) -> LearnerSpec:
    """The learner whose config type ``cfg`` is."""
    for spec in LEARNERS.values():
        if type(cfg) is spec.config_type:
            return spec
    raise TypeError(f"no learner is registered for {type(cfg).__name__} (registered: "
                    f"{', '.join(s.config_type.__name__ for s in LEARNERS.values())}); see mgvn.runner.register_learner")


def learner_of(payload: dict) -> LearnerSpec:
    """The learner of a stored result: its ``"learner"``, else the one whose method it names, else A3C."""
    if payload.get("learner") in LEARNERS:
        return LEARNERS[payload["learner"]]
    method = (payload.get("config") or {}).get("method")
    for spec in LEARNERS.values():
        if method in spec.methods:
            return spec
    return LEARNERS["a3c"]


# ------------------------------------------------------------------ provenance and names

def run_name(cfg) -> str:
    """``Bathroom-s0_2goals_a3c_seed0``; with several scenes
    ``Bathroom+Bedroom-s0_4goals_invdm+mgcl_multibranch_seed0`` (or ``_single-branch_``); a learner
    may name its runs itself (:attr:`LearnerSpec.name_of`)."""
    spec = learner_for(cfg)
    if spec.name_of is not None:
        return spec.name_of(cfg)
    if cfg.scenes is not None:
        model = "multibranch" if cfg.multibranch else "single-branch"
        return f"{'+'.join(cfg.scenes)}-s{cfg.scene_seed}_{cfg.num_goals}goals_{cfg.method}_{model}_seed{cfg.seed}"
    return f"{cfg.scene}-s{cfg.scene_seed}_{cfg.num_goals}goals_{cfg.method}_seed{cfg.seed}"


def result_path(out_dir: str | Path, cfg) -> Path:
    return Path(out_dir) / f"{run_name(cfg)}.json"


def final_checkpoint_path(out_dir: str | Path, cfg) -> Path:
    """Where :func:`run_one` keeps a finished run's last checkpoint (its trained network)."""
    return Path(out_dir) / "checkpoints" / f"{run_name(cfg)}.final.pt"


_finite, _unique_tmp, _write_json_atomic = finite, unique_tmp, write_json_atomic  # the names this module used


# ------------------------------------------------------------------ identity

class RunConflictError(ValueError):
    """A run of this name in the output folder was made (or is being made) with another configuration.

    ``conflicts``: ``[(run, where, [(field, stored, asked), ...]), ...]``.
    """

    def __init__(self, conflicts: list[tuple[str, str, list[tuple[str, object, object]]]], out_dir):
        self.conflicts, self.out_dir = conflicts, str(out_dir)
        lines = []
        for run, where, diffs in conflicts[:5]:
            d = "; ".join(f"{f}: {s!r} there, {a!r} asked" for f, s, a in diffs)
            lines.append(f"  {run} ({where}): {d}")
        more = f"\n  ... and {len(conflicts) - 5} more" if len(conflicts) > 5 else ""
        super().__init__(
            f"{len(conflicts)} run(s) in {out_dir} were made with another configuration under the same name:\n"
            + "\n".join(lines) + more +
            f"\nA folder holds one configuration per run name: choose another --out for this grid "
            f"(nothing was trained).")


def _field_defaults(config_type: type) -> dict:
    return {f.name: f.default for f in dataclasses.fields(config_type)}


_FIELD_DEFAULTS = _field_defaults(A3CConfig)


def _norm(name: str, v, defaults: dict = _FIELD_DEFAULTS):
    """A field's value in a form that compares equal across JSON round trips (tuples, 1 vs 1.0)."""
    if isinstance(defaults.get(name), float) and isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if isinstance(v, tuple):
        return list(v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):  # a nested config (A3CConfig.icm)
        return json.loads(json.dumps(dataclasses.asdict(v)))
    return v


def run_identity(cfg, eval_frames: int = DEFAULT_EVAL_FRAMES,
                 eval_episodes_per_goal: int = DEFAULT_EVAL_EPISODES_PER_GOAL) -> dict:
    """Everything that determines a run's result: the configuration but :data:`IDENTITY_EXCLUDED`, and the evaluation.

    The learner's ``unused_fields`` drops the fields that change nothing for the run (A3C:
    :func:`_without_unused_fields`), so that adding a field keeps every stored identity.
    """
    spec = learner_for(cfg)
    defaults = _field_defaults(spec.config_type)
    d = {k: _norm(k, v, defaults) for k, v in dataclasses.asdict(cfg).items() if k not in IDENTITY_EXCLUDED}
    d["eval_frames"], d["eval_episodes_per_goal"] = int(eval_frames), int(eval_episodes_per_goal)
    return spec.unused_fields(d)


# Fields added for several scenes (Sec. V-C), left out of a one-scene run's identity at their defaults:
# a one-scene run keeps the identity (and hash) it had before they existed.
MULTISCENE_DEFAULTS = {"scenes": None, "multibranch": False}


def _without_unused_fields(identity: dict) -> dict:
    """``identity`` without the fields that change nothing for it: the InvDM's where the method has no
    InvDM, the ICM's where it has none, and the multi-scene fields of a one-scene run
    (:data:`MULTISCENE_DEFAULTS`)."""
    identity = {k: v for k, v in identity.items() if not (k in MULTISCENE_DEFAULTS and v == MULTISCENE_DEFAULTS[k])}
    if identity.get("method") != "icm":  # the curiosity module's settings change nothing for another method
        identity.pop("icm", None)
    if TRAINER_METHODS.get(identity.get("method"), (True,))[0]:
        return identity
    return {k: v for k, v in identity.items() if k not in INVDM_ONLY_FIELDS}


def identity_hash(identity: dict) -> str:
    """A short, stable hash of :func:`run_identity` (sha256 of its canonical JSON)."""
    return hashlib.sha256(json.dumps(identity, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


# Results written before ``init`` and ``clip_per_part`` were configuration fields: what their code did.
# Orthogonal initialisation and per-part clipping were hard-wired from commit 3c3f3b6 until
# 505891a made them fields; the results of every earlier commit used PyTorch's default
# initialisation and one global clip (as mgvn.a3c assumes for old checkpoints).
_HARDWIRED_ORTHOGONAL = ("3c3f3b6", "4c409e2", "6ef13e5", "e612a82", "ae8ffc5")
_LEGACY_BEFORE_FIELDS = {"init": "pytorch", "clip_per_part": False}
# Results written before ``invdm_update`` was a field: every one summed the two losses.
_LEGACY_JOINT = {"invdm_update": "joint"}


def stored_identity(payload: dict) -> dict:
    """The identity of a stored result, also of one written before results recorded it.

    Fields missing from an old result's ``config`` take the value its code used (see
    ``_HARDWIRED_ORTHOGONAL``), or the default; missing evaluation sizes are the
    defaults of the time, 20,000 frames and 20 episodes per goal.
    """
    spec = learner_of(payload)
    raw = dict(payload.get("config", {}))
    if spec.legacy_fields is not None:
        raw = spec.legacy_fields(raw, payload)
    defaults = _field_defaults(spec.config_type)
    d = {k: _norm(k, raw.get(k, default), defaults) for k, default in defaults.items() if k not in IDENTITY_EXCLUDED}
    d["eval_frames"] = int(payload.get("eval_frames", DEFAULT_EVAL_FRAMES))
    d["eval_episodes_per_goal"] = int(payload.get("eval_episodes_per_goal", DEFAULT_EVAL_EPISODES_PER_GOAL))
    return spec.unused_fields(d)


def _a3c_legacy_fields(raw: dict, payload: dict) -> dict:
    """A3C results written before ``init``, ``clip_per_part`` and ``invdm_update`` were fields: what their code did."""
    raw = dict(raw)
    commit = str((payload.get("provenance") or {}).get("commit") or "")
    for k, before in _LEGACY_BEFORE_FIELDS.items():
        if k not in raw:
            raw[k] = _FIELD_DEFAULTS[k] if commit[:7] in _HARDWIRED_ORTHOGONAL else before
    for k, before in _LEGACY_JOINT.items():
        raw.setdefault(k, before)
    return raw


def identity_diff(stored: dict, asked: dict) -> list[tuple[str, object, object]]:
    """``[(field, stored value, asked value)]`` where two identities differ."""
    keys = list(asked) + [k for k in stored if k not in asked]
    return [(k, stored.get(k), asked.get(k)) for k in keys
            if json.dumps(stored.get(k), sort_keys=True) != json.dumps(asked.get(k), sort_keys=True)]


def _read_json(path: Path):
    """A stored result file, ``None`` if there is none; a damaged one raises :class:`ResultFileError`."""
    try:
        return read_result(path)
    except FileNotFoundError:
        return None


# ------------------------------------------------------------------ the event log

_HOST = platform.node()
_LOGS: dict[tuple[int, str], Path] = {}


def _owner_tag() -> str:
    return f"{_HOST}:{os.getpid()}"


def log_event(out_dir: str | Path, run: str, event: str, **fields) -> None:
    """Append one line to this process's own event log under ``<out>/events/``."""
    out_dir = Path(out_dir)
    key = (os.getpid(), str(out_dir.resolve()))
    if key not in _LOGS:
        (out_dir / "events").mkdir(parents=True, exist_ok=True)
        _LOGS[key] = out_dir / "events" / f"{_HOST}.{os.getpid()}.{uuid.uuid4().hex[:8]}.jsonl"
    line = json.dumps({"t": time.time(), "run": run, "event": event, "owner": _owner_tag(), **fields}) + "\n"
    fd = os.open(_LOGS[key], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


def read_events(out_dir: str | Path, run: str | None = None) -> list[dict]:
    """Every logged event under ``<out>/events/`` (of one run, if given), oldest first."""
    rows = []
    for p in sorted((Path(out_dir) / "events").glob("*.jsonl")):
        for line in p.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line being written just now
                continue
    return sorted((r for r in rows if run is None or r["run"] == run), key=lambda r: r["t"])


# ------------------------------------------------------------------ claims

def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def _proc_start(pid: int) -> tuple[str | None, int | None]:
    """``(state, start time in clock ticks since boot)`` of a process from ``/proc``; Nones if unknown."""
    try:
        s = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None, None
    rest = s[s.rindex(")") + 2:].split()
    return rest[0], int(rest[19])


_BOOT_ID = _boot_id()


def _pid_alive(pid: int, started: int | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    state, start = _proc_start(pid)
    if state is not None and state in "ZX":  # killed, not yet reaped
        return False
    return not (started is not None and start is not None and start != started)  # else: the pid was reused


def _owner() -> dict:
    return {"host": _HOST, "pid": os.getpid(), "proc_start": _proc_start(os.getpid())[1], "boot_id": _BOOT_ID,
            "started": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "token": uuid.uuid4().hex}


def _claim_path(out_dir: Path, run: str, gen: int, kind: str = "claim") -> Path:
    return out_dir / "claims" / f"{run}.{gen}.{kind}"


@dataclasses.dataclass
class ClaimState:
    """The current claim generation of a run, as a reader sees it."""

    gen: int  # -1: never claimed
    info: dict | None  # the claim file's contents (None: unreadable, e.g. being written)
    alive: bool
    reason: str  # why it is alive or dead

    @property
    def owner(self) -> str:
        return f"{self.info['owner']['host']}:{self.info['owner']['pid']}" if self.info else "unknown"


def claim_state(out_dir: str | Path, run: str, now: float | None = None) -> ClaimState:
    """Read the run's newest claim generation and judge whether its owner is alive."""
    out_dir = Path(out_dir)
    gen = -1
    while _claim_path(out_dir, run, gen + 1).exists():
        gen += 1
    if gen < 0:
        return ClaimState(-1, None, False, "never claimed")
    path = _claim_path(out_dir, run, gen)
    try:
        with open(path, "rb") as f:  # open, then fstat: NFS revalidates attributes on open
            mtime = os.fstat(f.fileno()).st_mtime
            raw = f.read()
    except FileNotFoundError:
        return ClaimState(gen, None, True, "vanished while read")  # cannot happen: claims are never deleted
    try:
        info = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        info = None
    released = _read_json_quiet(_claim_path(out_dir, run, gen, "released"))
    if released is not None:
        return ClaimState(gen, info, False, f"released ({released.get('outcome', '?')})")
    age = (time.time() if now is None else now) - mtime
    owner = (info or {}).get("owner", {})
    if owner.get("host") == _HOST:
        if owner.get("boot_id") and _BOOT_ID and owner["boot_id"] != _BOOT_ID:
            return ClaimState(gen, info, False, "its host rebooted since")
        if not _pid_alive(int(owner["pid"]), owner.get("proc_start")):
            return ClaimState(gen, info, False, f"process {owner['pid']} on this host is gone")
    if age > STALE_AFTER_S:
        return ClaimState(gen, info, False, f"no heartbeat for {age:.0f} s (> {STALE_AFTER_S:g} s)")
    return ClaimState(gen, info, True, f"heartbeat {age:.0f} s ago")


def _read_json_quiet(path: Path):
    try:
        return json.loads(path.read_text() or "{}")
    except FileNotFoundError:
        return None
    except json.JSONDecodeError:
        return {}


class ClaimLost(RuntimeError):
    """This process's claim was taken over by another runner (it was judged dead)."""


class Claim:
    """A claim this process holds: heartbeat while it lives; :meth:`release` when done."""

    def __init__(self, out_dir: Path, run: str, gen: int, info: dict):
        self.out_dir, self.run, self.gen, self.info = out_dir, run, gen, info
        self.path = _claim_path(out_dir, run, gen)
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name=f"heartbeat {run}", daemon=True)
        self._thread.start()

    def _beat(self):
        while not self._stop.wait(HEARTBEAT_S):
            try:
                if _claim_path(self.out_dir, self.run, self.gen + 1).exists():
                    self.lost.set()
                    return
                os.utime(self.path)
            except OSError:  # a hiccup of the file system: try again at the next beat
                continue

    def check(self, *_):
        """Raise :class:`ClaimLost` if another runner took the run over (a training callback)."""
        if self.lost.is_set():
            raise ClaimLost(f"{self.run}: claim generation {self.gen} was taken over")

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5)

    def release(self, outcome: str) -> None:
        self.stop()
        try:
            fd = os.open(_claim_path(self.out_dir, self.run, self.gen, "released"), os.O_WRONLY | os.O_CREAT | os.O_EXCL,
                         0o644)
        except FileExistsError:
            return
        try:
            os.write(fd, json.dumps({"outcome": outcome, "t": time.time()}).encode())
        finally:
            os.close(fd)


def acquire_claim(out_dir: str | Path, run: str, identity: dict | None = None) -> Claim | ClaimState:
    """Claim a run: a :class:`Claim` if this process now holds it, else the live :class:`ClaimState`.

    Creating generation ``g + 1`` (``O_CREAT | O_EXCL``) is the only way to take a run whose
    generation ``g`` is dead, so concurrent takers race on one atomic create: one wins.
    """
    out_dir = Path(out_dir)
    (out_dir / "claims").mkdir(parents=True, exist_ok=True)
    while True:
        st = claim_state(out_dir, run)
        if st.alive:
            return st
        info = {"run": run, "gen": st.gen + 1, "owner": _owner(),
                "config_hash": identity_hash(identity) if identity else None, "identity": identity}
        try:
            fd = os.open(_claim_path(out_dir, run, st.gen + 1), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            continue  # another runner was faster: look again
        try:
            os.write(fd, json.dumps(info).encode())
        finally:
            os.close(fd)
        if st.gen >= 0:
            log_event(out_dir, run, "takeover", gen=st.gen + 1, previous=st.owner, reason=st.reason)
        return Claim(out_dir, run, st.gen + 1, info)


# ------------------------------------------------------------------ one run

def evaluate_policy(result_net, scene, goals, frames: int, episodes_per_goal: int, seed: int = 12345,
                    branch: int | None = None, policy: Callable = NetworkPolicy) -> dict:
    """Greedy and sampling evaluation of a trained network, beside random and oracle.

    ``branch``: the scene's index among a multibranch network's scenes (see :class:`NetworkPolicy`);
    ``policy(net, scene, greedy, branch)``: the learner's policy (:attr:`LearnerSpec.policy`).
    """
    out = {}
    for name, greedy in (("greedy", True), ("sampling", False)):
        ep = evaluate_episodes(scene, policy(result_net, scene, greedy, branch), goals, episodes_per_goal, seed=seed)
        out[name] = {"episodes_per_2000_frames": evaluate_frames(scene, policy(result_net, scene, greedy, branch),
                                                                 goals, frames, seed=seed), **ep.summary()}
    out["random"] = {"episodes_per_2000_frames": evaluate_frames(scene, RandomPolicy(), goals, frames, seed=seed)}
    out["oracle"] = {"episodes_per_2000_frames": evaluate_frames(scene, ShortestPathPolicy(scene), goals, frames, seed=seed)}
    return out


def evaluate_scenes(result_net, scenes, goals_per_scene, frames: int, episodes_per_goal: int,
                    seed: int = 12345, policy: Callable = NetworkPolicy) -> tuple[dict, dict]:
    """:func:`evaluate_policy` in each of several scenes, and over all of them: ``(overall, per_scene)``.

    ``scenes``: the run's scenes in order (a multibranch network acts in branch ``k`` in
    scene ``k``); ``goals_per_scene``: each scene's goals (local ids). Each scene is
    evaluated for ``frames`` frames on its own goals. ``overall`` has
    :func:`evaluate_policy`'s layout: the paper's metric over all scenes' goals (all
    episodes over all frames, so the mean of the scenes' values), and the episode
    statistics over every scene's episodes (means over scenes, each with the same
    number of episodes per goal and the same number of goals). ``per_scene`` maps scene
    name to its :func:`evaluate_policy`.
    """
    per_scene = {sc.name: evaluate_policy(result_net, sc, g, frames, episodes_per_goal, seed=seed, branch=k,
                                          policy=policy)
                 for k, (sc, g) in enumerate(zip(scenes, goals_per_scene))}
    overall = {}
    for policy in ("greedy", "sampling", "random", "oracle"):
        rows = [r[policy] for r in per_scene.values()]
        overall[policy] = {key: _mean_or_none([row[key] for row in rows]) for key in rows[0]}
        if "episodes" in rows[0]:
            overall[policy]["episodes"] = int(sum(row["episodes"] for row in rows))
    return overall, per_scene


def _mean_or_none(values):
    """The mean of the finite values (a mean length of no successful episode is NaN); None if there are none."""
    v = [float(x) for x in values if x is not None and x == x]
    return float(np.mean(v)) if v else None


def _check_result(path: Path, identity: dict, out_dir) -> bool:
    """True if the run's result exists and matches ``identity``; :class:`RunConflictError` if it differs."""
    payload = _read_json(path)
    if payload is None:
        return False
    diffs = identity_diff(stored_identity(payload), identity)
    if diffs:
        raise RunConflictError([(path.stem, "result", diffs)], out_dir)
    return True


def _claim_conflict(out_dir: Path, run: str, identity: dict) -> list | None:
    """The differences to the configuration of the run's newest claim, if it still matters.

    It matters while its owner lives, or while the checkpoint it left can be resumed.
    """
    st = claim_state(out_dir, run)
    if st.info is None or not st.info.get("identity"):
        return None
    if not (st.alive or (out_dir / "checkpoints" / f"{run}.pt").exists()):
        return None
    return identity_diff(st.info["identity"], identity) or None


def _ckpt_frames_and_threads(ckpt: Path) -> tuple[int, int | None]:
    if not ckpt.exists():
        return 0, None
    d = load_checkpoint(ckpt)
    return int(d["frames"]), json.loads(d["config"]).get("threads_per_worker")


def attempt_run(cfg, out_dir: str | Path, eval_frames: int = DEFAULT_EVAL_FRAMES,
                eval_episodes_per_goal: int = DEFAULT_EVAL_EPISODES_PER_GOAL, progress: bool = False,
                threads_per_worker: int | None = None) -> dict:
    """Train and evaluate one run unless it is finished or another runner holds it; never waits.

    Returns ``{"run", "status", "path", "wall_s"}`` with ``status`` one of ``done`` (found
    finished), ``trained`` (by this call) or ``busy`` (held by a live owner, or taken
    over from this call). ``threads_per_worker`` (if given) replaces ``cfg``'s for a run
    that starts afresh (a resumed run keeps its checkpoint's: the trainer insists).
    """
    import torch

    out_dir = Path(out_dir)
    spec = learner_for(cfg)
    name, path = run_name(cfg), result_path(out_dir, cfg)
    identity = run_identity(cfg, eval_frames, eval_episodes_per_goal)
    t0 = time.time()
    out = {"run": name, "path": str(path), "wall_s": 0.0}
    if _check_result(path, identity, out_dir):
        return {**out, "status": "done"}
    diffs = _claim_conflict(out_dir, name, identity)
    if diffs:
        raise RunConflictError([(name, "claim", diffs)], out_dir)
    claim = acquire_claim(out_dir, name, identity)
    if isinstance(claim, ClaimState):
        log_event(out_dir, name, "busy", holder=claim.owner, gen=claim.gen)
        return {**out, "status": "busy", "holder": claim.owner}
    try:
        if _check_result(path, identity, out_dir):  # finished by another runner before we claimed it
            log_event(out_dir, name, "skip", gen=claim.gen)
            claim.release("found finished")
            return {**out, "status": "done"}
        ckpt = out_dir / "checkpoints" / f"{name}.pt"
        frames0, ckpt_threads = _ckpt_frames_and_threads(ckpt)
        run_cfg = cfg
        if ckpt_threads is not None:
            run_cfg = dataclasses.replace(cfg, threads_per_worker=int(ckpt_threads))
        elif threads_per_worker is not None and cfg.threads_per_worker == 0:
            run_cfg = dataclasses.replace(cfg, threads_per_worker=int(threads_per_worker))
        log_event(out_dir, name, "start", gen=claim.gen, config_hash=identity_hash(identity), resume_frames=frames0)
        res = spec.train(run_cfg, checkpoint=ckpt, progress=progress, callback=claim.check)
        slot = run_cfg.num_workers * run_cfg.threads_per_worker
        torch.set_num_threads(slot if slot > 0 else (os.cpu_count() or 1))  # the run's cores, its workers gone
        stats = {k: v for k, v in res.stats.items() if k not in ("episode_lengths", "episodes_per_scene")}
        multi = {}
        if cfg.scenes is None:
            scene = load_scene(cfg.scene, cfg.scene_seed)
            evaluation = evaluate_policy(res.net, scene, res.goals, eval_frames, eval_episodes_per_goal,
                                         policy=spec.policy)
            health = spec.health(res.net, scene.observations, res.goals, None) if spec.health else None
        else:  # several scenes (Sec. V-C): evaluated in each, and over all of them
            scenes = res.scene_set.scenes
            goals = res.goals_per_scene
            evaluation, per_scene = evaluate_scenes(res.net, scenes, [goals[sc.name] for sc in scenes], eval_frames,
                                                    eval_episodes_per_goal, policy=spec.policy)
            health = (spec.health(res.net, scenes[0].observations, goals[scenes[0].name], 0) if spec.health
                      else None)
            multi = {"scenes": list(res.scene_set.names), "goals_per_scene": goals, "final_eval_per_scene": per_scene,
                     "scene_curves": {n: c.tolist() for n, c in zip(res.scene_set.names, res.scene_curves)}}
        payload = {"name": name, "learner": spec.name, "config": dataclasses.asdict(run_cfg), "seed": cfg.seed,
                   "config_hash": identity_hash(identity), "eval_frames": int(eval_frames),
                   "eval_episodes_per_goal": int(eval_episodes_per_goal),
                   "goals": res.goals.tolist(), "curve_frames": res.curve_frames.tolist(), "curve": res.curve.tolist(),
                   "frames": res.frames, "train_wall_time_s": res.wall_time, "wall_time_s": time.time() - t0,
                   "final_eval": evaluation, "train_stats": stats, **multi,
                   "feature_health": health, "provenance": provenance()}
        if spec.held_out is not None:
            payload["held_out_eval"] = spec.held_out(res)
        claim.check()
        _write_json_atomic(path, payload)
        if ckpt.exists():
            os.replace(ckpt, final_checkpoint_path(out_dir, cfg))
        log_event(out_dir, name, "finish", gen=claim.gen, frames=int(res.frames), wall_s=round(time.time() - t0, 2))
        claim.release("finished")
        return {**out, "status": "trained", "wall_s": time.time() - t0}
    except ClaimLost:
        claim.stop()
        log_event(out_dir, name, "lost", gen=claim.gen)
        return {**out, "status": "busy", "holder": "the runner that took it over"}
    except BaseException as e:
        log_event(out_dir, name, "fail", gen=claim.gen, error=f"{type(e).__name__}: {e}"[:500])
        claim.release(f"failed: {type(e).__name__}")
        raise


def run_one(cfg, out_dir: str | Path, eval_frames: int = DEFAULT_EVAL_FRAMES,
            eval_episodes_per_goal: int = DEFAULT_EVAL_EPISODES_PER_GOAL, progress: bool = False) -> Path:
    """Train and evaluate one run; write ``<out_dir>/<run_name>.json``; skip it if finished.

    A finished run with another configuration under the same name is refused
    (:class:`RunConflictError`). If another runner holds the run, this waits for it
    (and takes the run over should its owner die). The checkpoint
    ``<out_dir>/checkpoints/<run_name>.pt`` lets a killed run resume; once the result
    is written it is renamed to ``<run_name>.final.pt``, so the trained network stays on
    disk (``python -m mgvn evaluate``).
    """
    while True:
        r = attempt_run(cfg, out_dir, eval_frames, eval_episodes_per_goal, progress)
        if r["status"] != "busy":
            return Path(r["path"])
        time.sleep(POLL_S)


# ------------------------------------------------------------------ executors

def _attempt_job(job) -> dict:
    cfg, out_dir, eval_frames, eval_eps, *rest = job
    return attempt_run(cfg, out_dir, eval_frames, eval_eps, threads_per_worker=rest[0] if rest else None)


def _run_job(args) -> str:
    """One job of the old interface: ``(cfg, out_dir, eval_frames, eval_episodes_per_goal) -> result path``."""
    cfg, out_dir, eval_frames, eval_eps = args[:4]
    return str(run_one(cfg, out_dir, eval_frames, eval_eps))


class LocalExecutor:
    """Runs jobs in up to ``max_parallel`` local processes (1: in this process, one after another).

    With more than one, each learner of a run that leaves ``threads_per_worker`` at 0 gets
    ``cores // (max_parallel * num_workers)`` torch threads, so runs do not oversubscribe
    the cores.
    """

    def __init__(self, max_parallel: int = 1):
        if isinstance(max_parallel, bool) or int(max_parallel) < 1:
            raise ValueError(f"max_parallel must be a positive integer, got {max_parallel!r}")
        self.max_parallel = int(max_parallel)

    def describe(self) -> str:
        return "in this process" if self.max_parallel == 1 else f"in {self.max_parallel} local processes"

    def run_all(self, jobs: Sequence[tuple], fn: Callable = _attempt_job, on_result: Callable | None = None) -> list:
        """``fn`` of every job, in order; ``on_result(result)`` as each finishes."""
        jobs = list(jobs)
        if self.max_parallel == 1:
            out = []
            for j in jobs:
                out.append(fn(j))
                if on_result:
                    on_result(out[-1])
            return out
        cores = os.cpu_count() or 1
        if fn is _attempt_job:
            jobs = [(*j[:4], max(1, cores // (self.max_parallel * j[0].num_workers))) for j in jobs]
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(self.max_parallel, mp_context=ctx) as pool:
            futs = {pool.submit(fn, j): i for i, j in enumerate(jobs)}
            out = [None] * len(jobs)
            try:
                for f in cf.as_completed(futs):
                    out[futs[f]] = f.result()
                    if on_result:
                        on_result(out[futs[f]])
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            return out


_RAY_HINT = "the Ray executor needs Ray: pip install -e '.[cluster]' (or pip install 'ray>=2.40')"


class RayExecutor:
    """Runs each job as one Ray task asking for ``num_cpus = cfg.num_workers``.

    ``address=None`` starts a private local Ray (this machine only, listening on 127.0.0.1,
    no dashboard, its files in a fresh temporary folder) when :meth:`run_all` first needs
    it; an address (``"auto"``, ``"10.0.0.5:6379"``, ``"ray://..."``) joins that cluster.
    ``num_cpus`` caps a local Ray's CPUs (default: all). A task whose worker dies is
    retried up to ``max_retries`` times; the retry takes the dead worker's claim over and
    resumes from the run's checkpoint. Every node must see ``out_dir`` at the same path
    (a shared file system) and have the same mgvn installed.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3,
                 temp_dir: str | None = None):
        try:
            import ray  # noqa: F401  (fail here, with the install hint, not in the middle of a grid)
        except ImportError as e:
            raise ImportError(_RAY_HINT) from e
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.address, self.num_cpus, self.max_retries, self.temp_dir = address, num_cpus, max_retries, temp_dir
        self._started = False
        self._own_temp = None
        self.startup_s: float | None = None

    def describe(self) -> str:
        return f"on the Ray cluster at {self.address}" if self.address else "on a local Ray (127.0.0.1)"

    def _connect(self):
        import ray

        if ray.is_initialized():
            return ray
        t0 = time.time()
        if self.address:
            ray.init(address=self.address, log_to_driver=False)
        else:
            import ray._private.ray_constants as rc  # private, but the only switch for a loopback-only node

            if self.temp_dir is None:  # short: Ray's socket paths under it must stay below 108 characters
                self.temp_dir = self._own_temp = tempfile.mkdtemp(prefix="mgvn-ray-")
            old_env, old_flag = os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"), rc.ENABLE_RAY_CLUSTER
            # Ray binds every interface unless it thinks it may not form a cluster; then it
            # uses 127.0.0.1 as the node address and binds its servers to it.
            os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
            rc.ENABLE_RAY_CLUSTER = False
            try:
                ray.init(address="local", num_cpus=self.num_cpus, include_dashboard=False,
                         _node_ip_address="127.0.0.1", _temp_dir=self.temp_dir, log_to_driver=False)
            finally:
                rc.ENABLE_RAY_CLUSTER = old_flag
                if old_env is None:
                    os.environ.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
                else:
                    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = old_env
            self._started = True
        self.startup_s = time.time() - t0
        return ray

    def run_all(self, jobs: Sequence[tuple], fn: Callable = _attempt_job, on_result: Callable | None = None) -> list:
        """One task per job; results in job order; ``on_result(result)`` as each task returns."""
        jobs = list(jobs)
        if not jobs:
            return []
        ray = self._connect()
        remote = ray.remote(fn)
        refs = []
        for j in jobs:
            cfg = j[0]
            if fn is _attempt_job:
                j = (*j[:4], 1)  # each learner its own core: the task holds num_workers CPUs
            refs.append(remote.options(num_cpus=cfg.num_workers, max_retries=self.max_retries, retry_exceptions=False,
                                       name=run_name(cfg)).remote(j))
        index = {r: i for i, r in enumerate(refs)}
        out = [None] * len(refs)
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for r in done:
                    out[index[r]] = ray.get(r)
                    if on_result:
                        on_result(out[index[r]])
        except BaseException:
            for r in pending:
                ray.cancel(r)
            raise
        return out

    def close(self):
        """Shut down the local Ray this executor started (a joined cluster keeps running)."""
        if self._started:
            import ray

            ray.shutdown()
            self._started = False
            for _ in range(5):  # Ray's processes may still be writing their last logs
                if not self._own_temp or not os.path.exists(self._own_temp):
                    break
                shutil.rmtree(self._own_temp, ignore_errors=True)
                time.sleep(0.2)
            self._own_temp = self.temp_dir = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(kind: str = "local", parallel: int = 1, ray_address: str | None = None):
    """``local``: :class:`LocalExecutor` (``parallel`` processes); ``ray``: :class:`RayExecutor`.

    For Ray, ``parallel`` is not used: Ray runs as many runs at once as the cluster has
    CPUs for (each asks for ``num_workers``).
    """
    if kind == "local":
        if ray_address:
            raise ValueError("a Ray address needs the ray executor (--executor ray)")
        return LocalExecutor(parallel)
    if kind == "ray":
        return RayExecutor(address=ray_address)
    raise ValueError(f"unknown executor {kind!r} (choose local or ray)")


# ------------------------------------------------------------------ grids

def grid_status(configs: Iterable, out_dir: str | Path, eval_frames: int = DEFAULT_EVAL_FRAMES,
                eval_episodes_per_goal: int = DEFAULT_EVAL_EPISODES_PER_GOAL) -> dict[str, str]:
    """``run -> done | resume | new | held by HOST:PID`` for a grid; writes nothing.

    Raises :class:`RunConflictError` listing every run whose stored result, live claim
    or resumable checkpoint belongs to another configuration, or that the grid itself
    lists twice with different configurations.
    """
    out_dir = Path(out_dir)
    status, conflicts, seen = {}, [], {}
    for cfg in configs:
        name, ident = run_name(cfg), run_identity(cfg, eval_frames, eval_episodes_per_goal)
        if name in seen:
            d = identity_diff(seen[name], ident)
            if d:
                conflicts.append((name, "twice in this grid", d))
            continue
        seen[name] = ident
        payload = _read_json(result_path(out_dir, cfg))
        if payload is not None:
            d = identity_diff(stored_identity(payload), ident)
            if d:
                conflicts.append((name, "result", d))
            status[name] = "done"
            continue
        d = _claim_conflict(out_dir, name, ident)
        if d:
            conflicts.append((name, "claim", d))
            continue
        st = claim_state(out_dir, name)
        if st.alive:
            status[name] = f"held by {st.owner}"
        else:
            status[name] = "resume" if (out_dir / "checkpoints" / f"{name}.pt").exists() else "new"
    if conflicts:
        raise RunConflictError(conflicts, out_dir)
    return status


class GridProgress:
    """One line on stderr per finished run: runs done of total, and an estimate of the time left."""

    def __init__(self, total: int, done: int, stream=None, enabled: bool = True):
        self.total, self.done, self.trained = total, done, 0
        self.t0 = time.time()
        self.stream, self.enabled = stream, enabled

    def _print(self, msg: str):
        if self.enabled:
            print(msg, file=self.stream or sys.stderr, flush=True)

    def start(self, todo: int, where: str):
        self._print(f"grid: {self.total} runs, {self.done} finished, {todo} to run {where}")

    def update(self, r: dict):
        if r["status"] == "busy":
            self._print(f"grid: {r['run']} is held by {r.get('holder')}; will wait for it")
            return
        self.done += 1
        if r["status"] == "trained":
            self.trained += 1
        left = self.total - self.done
        eta = ""
        if left and self.trained:
            eta = f", about {_fmt_s((time.time() - self.t0) / self.trained * left)} left"
        how = f"trained in {_fmt_s(r['wall_s'])}" if r["status"] == "trained" else "finished elsewhere"
        self._print(f"grid: {self.done}/{self.total} done ({r['run']} {how}{eta})")


def _fmt_s(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h")


def run_grid(configs: Sequence, out_dir: str | Path, executor=None, eval_frames: int = DEFAULT_EVAL_FRAMES,
             eval_episodes_per_goal: int = DEFAULT_EVAL_EPISODES_PER_GOAL, wait: bool = True,
             progress: bool = True) -> list[str]:
    """Run every configuration not finished yet in ``out_dir``; return all result paths.

    First checks the whole grid (:func:`grid_status`: a conflicting configuration stops it
    before anything trains). Runs that other runners hold are left to them; with
    ``wait`` (default) this returns only once those are finished too, taking over any whose
    owner dies, so every path returned exists. Progress goes to stderr.
    """
    out_dir = Path(out_dir)
    configs = list(configs)
    status = grid_status(configs, out_dir, eval_frames, eval_episodes_per_goal)
    unique = {run_name(c): c for c in configs}
    todo = [c for n, c in unique.items() if status[n] != "done"]
    executor = executor or LocalExecutor(1)
    prog = GridProgress(len(unique), len(unique) - len(todo), enabled=progress)
    if todo or progress:
        prog.start(len(todo), executor.describe() if hasattr(executor, "describe") else type(executor).__name__)
    absolute = out_dir.resolve()  # workers elsewhere (Ray) need no working directory of ours
    while todo:
        outcomes = executor.run_all([(c, absolute, eval_frames, eval_episodes_per_goal) for c in todo],
                                    on_result=prog.update)
        busy = [c for c, r in zip(todo, outcomes) if r["status"] == "busy"]
        if not busy or not wait:
            break
        todo = _wait_for_others(busy, out_dir, eval_frames, eval_episodes_per_goal, prog)
    return [str(out_dir / f"{run_name(c)}.json") for c in configs]


def _wait_for_others(busy: list, out_dir: Path, eval_frames, eval_eps, prog: GridProgress) -> list:
    """Wait until some of ``busy`` can be claimed (returned) or all are finished by their holders."""
    waiting = list(busy)
    while waiting:
        time.sleep(POLL_S)
        free = []
        for c in list(waiting):
            ident = run_identity(c, eval_frames, eval_eps)
            if _check_result(result_path(out_dir, c), ident, out_dir):
                waiting.remove(c)
                prog.update({"run": run_name(c), "status": "done", "wall_s": 0.0})
            elif not claim_state(out_dir, run_name(c)).alive:
                free.append(c)
        if free:
            return waiting  # the free ones are claimed next; the rest come back busy at once
    return []


# ------------------------------------------------------------------ the registered learners

def _a3c_policy(net, scene, greedy: bool, branch: int | None = None) -> NetworkPolicy:
    return NetworkPolicy(net, scene, greedy, branch)


def _a3c_health(net, observations, goals, branch):
    return feature_health(net, observations, goals, branch=branch)


def _a3c_network(cfg: A3CConfig):
    from .nets import MultigoalNet

    return MultigoalNet(init=cfg.init, branches=cfg.num_branches)


register_learner(LearnerSpec("a3c", A3CConfig, tuple(TRAINER_METHODS), a3c.train, _a3c_policy, _without_unused_fields,
                             _a3c_legacy_fields, _a3c_health, _a3c_network))


def _register_baselines() -> None:
    from .baselines import dqn, tdvn

    register_learner(LearnerSpec("dqn", dqn.DQNConfig, tuple(dqn.METHODS), dqn.train, dqn.QPolicy.make,
                                 dqn.identity_without_unused_fields, network=lambda cfg: dqn.GoalQNetwork()))
    register_learner(LearnerSpec("tdvn", tdvn.TdVNConfig, (tdvn.METHOD,), tdvn.train, tdvn.TdVNPolicy.make,
                                 tdvn.identity_without_unused_fields, network=tdvn.network))


def _register_generalisation() -> None:
    from .generalisation import train as gen

    register_learner(LearnerSpec("generalisation", gen.GeneralisationConfig, tuple(gen.METHODS), gen.train,
                                 gen.FeaturePolicy.make, gen.identity_without_unused_fields, network=gen.network,
                                 name_of=gen.run_name,
                                 held_out=gen.held_out_eval))


_register_baselines()
_register_generalisation()
