"""The grid runner: unique temporary files, run identity, claims and their takeover, two runners on one folder."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

import mgvn.runner as runner
from mgvn.a3c import A3CConfig
from mgvn.experiments import FIG6_FRAMES, RESULTS_DIR, fig6_grid
from mgvn.runner import (Claim, ClaimLost, ClaimState, LocalExecutor, RayExecutor, RunConflictError, acquire_claim,
                         attempt_run, claim_state, grid_status, identity_hash, make_executor, read_events, run_grid,
                         run_identity, run_name, stored_identity)

ROOT = Path(__file__).resolve().parent.parent
EVAL = dict(eval_frames=400, eval_episodes_per_goal=2)


def tiny(method="a3c", seed=0, frames=1000, **kw):
    """A run of a few seconds: the Bathroom, one synchronous learner with 4 environments."""
    return A3CConfig(scene="Bathroom", num_goals=2, method=method, seed=seed, total_frames=frames, num_workers=1,
                     envs_per_worker=4, checkpoint_every=500, threads_per_worker=1, **kw)


def count(events, run, event):
    return sum(e["run"] == run and e["event"] == event for e in events)


def write_claim(out, run, gen, host, pid, age_s=0.0, identity=None):
    """A claim file as another runner would have left it, its heartbeat ``age_s`` old."""
    p = out / "claims" / f"{run}.{gen}.claim"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps({"run": run, "gen": gen, "identity": identity,
                             "owner": {"host": host, "pid": pid, "proc_start": None, "boot_id": None, "token": "x"}}))
    t = time.time() - age_s
    os.utime(p, (t, t))
    return p


# ------------------------------------------------------------------ files

def test_two_writers_of_one_result_never_share_a_temporary_file(tmp_path):
    path, errors = tmp_path / "r.json", []

    def write(k):
        try:
            for i in range(150):
                runner._write_json_atomic(path, {"writer": k, "i": i, "pad": "x" * 2000})
        except Exception as e:  # noqa: BLE001  (any failure of either writer fails the test)
            errors.append(e)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert json.loads(path.read_text())["i"] == 149
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary file left


# ------------------------------------------------------------------ identity

def test_identity_is_the_whole_configuration_but_bookkeeping_and_includes_the_evaluation():
    base = run_identity(tiny(), **EVAL)
    assert run_identity(dataclasses.replace(tiny(), checkpoint_every=123, threads_per_worker=2), **EVAL) == base
    for change in (dict(total_frames=2000), dict(num_workers=2), dict(envs_per_worker=8), dict(lr=1e-3),
                   dict(goals=(3, 7)), dict(method="invdm")):
        assert identity_hash(run_identity(dataclasses.replace(tiny(), **change), **EVAL)) != identity_hash(base), change
    # the InvDM's weight and update rule are part of an InvDM run's identity, and of no other
    invdm = run_identity(tiny("invdm"), **EVAL)
    for change in (dict(invdm_coef=1.0), dict(invdm_update="joint")):
        assert run_identity(tiny("invdm", **change), **EVAL) != invdm, change
        assert run_identity(tiny(**change), **EVAL) == base, change
    assert run_identity(tiny(), eval_frames=401, eval_episodes_per_goal=2) != base
    assert run_identity(tiny(), eval_frames=400, eval_episodes_per_goal=3) != base
    assert set(runner.IDENTITY_EXCLUDED) == {"checkpoint_every", "threads_per_worker"}
    # a stored config read back from JSON (goals as a list, a float written as an int) is the same identity
    stored = {"config": {**dataclasses.asdict(tiny(goals=(3, 7))), "goals": [3, 7], "lr": tiny().lr},
              "eval_frames": 400, "eval_episodes_per_goal": 2}
    assert stored_identity(stored) == run_identity(tiny(goals=(3, 7)), **EVAL)
    assert stored_identity({"config": {**dataclasses.asdict(tiny()), "invdm_coef": 10}, **EVAL}) == base


def test_the_stored_fig6_results_are_recognised_and_left_untouched():
    before = {d: sorted((p.name, p.stat().st_mtime_ns) for p in (RESULTS_DIR / d).iterdir())
              for d in ("fig6", "fig6-summed-loss")}
    # the grid's A3C and MgCl runs and its InvDM runs (the separate update) are today's defaults' runs
    # seeds 0-2 of every cell, and the seeds 3 and 4 added where they decide a claim (results/fig6/README.md)
    status = grid_status(fig6_grid(FIG6_FRAMES, seeds=range(5), num_workers=2, envs_per_worker=8), RESULTS_DIR / "fig6")
    assert len(status) == 160 and set(status.values()) <= {"done", "new"}
    done = {name for name, state in status.items() if state == "done"}
    assert {p.stem for p in (RESULTS_DIR / "fig6").glob("*.json")} == done
    first_three = {n for n in status if not n.endswith(("seed3", "seed4"))}
    assert first_three <= done  # seeds 0-2 complete
    # the first grid's InvDM runs summed the two losses (invdm_update="joint") with the loss weighted 10
    first = grid_status(fig6_grid(FIG6_FRAMES, seeds=range(3), methods=("invdm", "invdm+mgcl"), num_workers=2,
                                  envs_per_worker=8, invdm_update="joint", invdm_coef=10.0),
                        RESULTS_DIR / "fig6-summed-loss")
    assert len(first) == 48 and set(first.values()) == {"done"}
    with pytest.raises(RunConflictError, match="invdm_update"):  # the two kinds never pass for each other
        grid_status(fig6_grid(FIG6_FRAMES, seeds=range(3), invdm_update="joint", invdm_coef=10.0), RESULTS_DIR / "fig6")
    assert {d: sorted((p.name, p.stat().st_mtime_ns) for p in (RESULTS_DIR / d).iterdir())
            for d in ("fig6", "fig6-summed-loss")} == before
    # a result from before `init` was a field: its commit had orthogonal weights and per-part clipping hard-wired ...
    old = json.loads((RESULTS_DIR / "fig6" / "Bathroom-s0_2goals_a3c_seed0.json").read_text())
    assert "init" not in old["config"] and "eval_frames" not in old
    assert stored_identity(old)["init"] == "orthogonal" and stored_identity(old)["clip_per_part"] is True
    # ... while older ones used PyTorch's defaults and one global clip
    older = json.loads((RESULTS_DIR / "fig6-pytorch-init" / "Bathroom-s0_2goals_invdm_seed0.json").read_text())
    assert stored_identity(older)["init"] == "pytorch" and stored_identity(older)["clip_per_part"] is False
    # every InvDM result from before `invdm_update` was a field summed the two losses
    assert "invdm_update" not in older["config"] and stored_identity(older)["invdm_update"] == "joint"
    with pytest.raises(RunConflictError, match=r"total_frames: 300000 there, 1000 asked"):
        grid_status(fig6_grid({"Bathroom": 1000}, seeds=range(1), scenes=("Bathroom",)), RESULTS_DIR / "fig6")


def test_stored_a3c_results_keep_their_identity_hashes():
    """The learner registry changed how an identity is computed, not what it is (hashes taken before it)."""
    pinned = {"fig6/Bathroom-s0_2goals_a3c_seed0.json": "f8bc7c2882b2b702",
              "fig6-summed-loss/Kitchen-s0_4goals_invdm+mgcl_seed2.json": "71ac14293b786e5c",
              "fig6-pytorch-init/Bathroom-s0_2goals_invdm_seed0.json": "da787f5dbc612f4a",
              "fig6/Bathroom-s0_2goals_invdm+mgcl_seed0.json": "405bcd69a74b1ad7"}
    for path, h in pinned.items():
        payload = json.loads((RESULTS_DIR / path).read_text())
        assert runner.learner_of(payload).name == "a3c"
        assert identity_hash(stored_identity(payload)) == h, path
    recorded = [json.loads(p.read_text()) for d in ("fig6", "pilot-invdm-weight")
                for p in sorted((RESULTS_DIR / d).rglob("*.json"))]
    recorded = [r for r in recorded if isinstance(r, dict) and r.get("config_hash")]
    assert len(recorded) >= 20
    for payload in recorded:  # results that recorded their hash when written
        assert identity_hash(stored_identity(payload)) == payload["config_hash"], payload["name"]


def test_a_learner_is_a_registered_config_type():
    from mgvn.baselines.dqn import DQNConfig

    assert runner.learner_for(tiny()).name == "a3c" and runner.learner_for(DQNConfig()).name == "dqn"
    with pytest.raises(TypeError, match="no learner is registered for int"):
        runner.learner_for(3)
    with pytest.raises(ValueError, match="already belong to learner 'a3c'"):
        runner.register_learner(dataclasses.replace(runner.LEARNERS["dqn"], name="other", methods=("a3c",)))
    # a DQN run is named like an A3C run; its identity leaves out HER's fields unless it uses HER
    dqn = DQNConfig(num_goals=2, total_frames=1000)
    assert run_name(dqn) == "Bathroom-s0_2goals_dqn_seed0"
    assert "her_k" not in run_identity(dqn) and run_identity(dqn) == run_identity(dataclasses.replace(dqn, her_k=8))
    her = dataclasses.replace(dqn, method="dqn+her")
    assert run_identity(her)["her_k"] == 4 and run_identity(her) != run_identity(dataclasses.replace(her, her_k=8))
    stored = {"learner": "dqn", "config": dataclasses.asdict(her), **EVAL}
    assert stored_identity(stored) == run_identity(her, **EVAL)


def test_another_configuration_under_the_same_name_is_refused_before_anything_trains(tmp_path, capsys):
    run_grid([tiny()], tmp_path, **EVAL)
    assert "grid: 1/1 done (Bathroom-s0_2goals_a3c_seed0 trained in" in capsys.readouterr().err
    r = json.loads((tmp_path / f"{run_name(tiny())}.json").read_text())
    assert r["config_hash"] == identity_hash(run_identity(tiny(), **EVAL)) and r["eval_frames"] == 400
    new_run = tiny(seed=1)  # listed first: it must not train either
    for cfgs, kw, words in (([new_run, tiny(frames=2000)], EVAL, ["total_frames: 1000 there, 2000 asked"]),
                            ([new_run, dataclasses.replace(tiny(), num_workers=2, envs_per_worker=2)], EVAL,
                             ["num_workers: 1 there, 2 asked", "envs_per_worker: 4 there, 2 asked"]),
                            ([new_run, tiny()], dict(eval_frames=800, eval_episodes_per_goal=2),
                             ["eval_frames: 400 there, 800 asked"])):
        with pytest.raises(RunConflictError) as e:
            run_grid(cfgs, tmp_path, **kw)
        assert isinstance(e.value, ValueError) and "choose another --out" in str(e.value)
        assert all(w in str(e.value) for w in words), str(e.value)
    events = read_events(tmp_path)
    assert [e["event"] for e in events] == ["start", "finish"]  # the first run only
    assert not (tmp_path / f"{run_name(new_run)}.json").exists()
    with pytest.raises(RunConflictError, match="twice in this grid"):
        grid_status([tiny(), tiny(lr=1e-3)], tmp_path / "elsewhere", **EVAL)
    assert not (tmp_path / "elsewhere").exists()  # checking writes nothing


# ------------------------------------------------------------------ claims

def test_a_claim_of_another_host_is_left_while_its_heartbeat_is_fresh_and_taken_over_once_stale(tmp_path):
    cfg, name = tiny(), run_name(tiny())
    claim = write_claim(tmp_path, name, 0, "elsewhere", 4242, age_s=5, identity=run_identity(cfg, **EVAL))
    assert grid_status([cfg], tmp_path, **EVAL) == {name: "held by elsewhere:4242"}
    run_grid([cfg], tmp_path, wait=False, progress=False, **EVAL)
    assert not (tmp_path / f"{name}.json").exists()
    assert [e["event"] for e in read_events(tmp_path)] == ["busy"]
    t = time.time() - runner.STALE_AFTER_S - 5
    os.utime(claim, (t, t))
    run_grid([cfg], tmp_path, progress=False, **EVAL)
    events = read_events(tmp_path, name)
    takeover = [e for e in events if e["event"] == "takeover"]
    assert len(takeover) == 1 and takeover[0]["previous"] == "elsewhere:4242" and "no heartbeat" in takeover[0]["reason"]
    assert count(events, name, "start") == 1 and count(events, name, "finish") == 1
    assert (tmp_path / f"{name}.json").exists() and (tmp_path / "claims" / f"{name}.1.released").exists()
    assert claim.exists()  # claims are never deleted: the history stays


def test_a_claim_of_a_process_gone_from_this_host_is_dead_at_once(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    write_claim(tmp_path, "r", 0, runner._HOST, p.pid, age_s=0)
    st = claim_state(tmp_path, "r")
    assert not st.alive and f"process {p.pid} on this host is gone" in st.reason
    write_claim(tmp_path, "r", 1, runner._HOST, os.getpid(), age_s=0)  # alive: this test
    assert claim_state(tmp_path, "r").alive
    assert isinstance(acquire_claim(tmp_path, "r"), ClaimState)


def test_of_many_runners_taking_over_one_dead_claim_exactly_one_wins(tmp_path):
    write_claim(tmp_path, "r", 0, "elsewhere", 1, age_s=runner.STALE_AFTER_S + 10)
    barrier, got = threading.Barrier(8), []

    def take():
        barrier.wait()
        got.append(acquire_claim(tmp_path, "r"))

    threads = [threading.Thread(target=take) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    winners = [c for c in got if isinstance(c, Claim)]
    assert len(winners) == 1 and winners[0].gen == 1
    assert all(isinstance(c, ClaimState) and c.alive and c.gen == 1 for c in got if c is not winners[0])
    assert sorted(p.name for p in (tmp_path / "claims").iterdir()) == ["r.0.claim", "r.1.claim"]
    winners[0].release("test")


def test_a_heartbeat_keeps_a_claim_fresh_and_a_superseded_owner_notices(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "HEARTBEAT_S", 0.05)
    c = acquire_claim(tmp_path, "r")
    old = time.time() - 1000
    os.utime(c.path, (old, old))
    time.sleep(0.4)
    assert c.path.stat().st_mtime > old + 900
    c.check()  # still ours
    write_claim(tmp_path, "r", 1, "elsewhere", 1)
    time.sleep(0.4)
    assert c.lost.is_set()
    with pytest.raises(ClaimLost):
        c.check()
    c.stop()


def test_a_run_whose_claim_is_taken_over_stops_training_and_writes_no_result(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "HEARTBEAT_S", 0.1)
    cfg = tiny(frames=200_000)  # minutes, if it were not stopped
    name = run_name(cfg)

    def supersede():
        while not (tmp_path / "claims" / f"{name}.0.claim").exists():
            time.sleep(0.05)
        time.sleep(1.0)
        write_claim(tmp_path, name, 1, "elsewhere", 1)

    threading.Thread(target=supersede, daemon=True).start()
    t0 = time.time()
    r = attempt_run(cfg, tmp_path, **EVAL)
    assert r["status"] == "busy" and time.time() - t0 < 30
    assert not (tmp_path / f"{name}.json").exists()
    assert [e["event"] for e in read_events(tmp_path)] == ["start", "lost"]
    assert not (tmp_path / "claims" / f"{name}.0.released").exists()  # not ours to release any more


def test_executors_are_made_by_name_and_bad_choices_are_refused():
    assert isinstance(make_executor("local", parallel=3), LocalExecutor) and make_executor("local", 3).max_parallel == 3
    with pytest.raises(ValueError, match="unknown executor 'slurm'"):
        make_executor("slurm")
    with pytest.raises(ValueError, match="needs the ray executor"):
        make_executor("local", ray_address="10.0.0.1:6379")
    with pytest.raises(ValueError, match="positive integer"):
        make_executor("local", parallel=0)
    try:
        import ray  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match=r"pip install -e '\.\[cluster\]'"):
            make_executor("ray")
    else:
        ex = make_executor("ray", ray_address="10.0.0.1:6379")
        assert isinstance(ex, RayExecutor) and ex.address == "10.0.0.1:6379"  # connects only when it runs


# ------------------------------------------------------------------ two runners

RUNNER = textwrap.dedent("""
    import sys
    from mgvn.a3c import A3CConfig
    from mgvn.runner import run_grid
    cfgs = [A3CConfig(scene="Bathroom", num_goals=2, method=m, seed=s, total_frames=2000, num_workers=1,
                      envs_per_worker=4, checkpoint_every=500, threads_per_worker=1)
            for s in (0, 1) for m in ("a3c", "mgcl")]
    paths = run_grid(cfgs, sys.argv[1], eval_frames=400, eval_episodes_per_goal=2)
    print(len(paths), "results")
""")


def test_two_runners_on_one_folder_split_the_work_and_train_each_run_once(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-c", RUNNER, str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=180) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert all("4 results" in o[0] for o in outs)
    names = [f"Bathroom-s0_2goals_{m}_seed{s}" for s in (0, 1) for m in ("a3c", "mgcl")]
    assert sorted(p.stem for p in tmp_path.glob("*.json")) == sorted(names)
    events = read_events(tmp_path)
    for n in names:
        assert count(events, n, "start") == 1 and count(events, n, "finish") == 1, [e for e in events if e["run"] == n]
    trainers = {e["owner"] for e in events if e["event"] == "finish"}
    assert len(trainers) == 2, events  # both runners trained
    assert any("left)" in o[1] for o in outs)  # progress with an estimate of the time left
    assert not list(tmp_path.rglob("*.tmp"))
