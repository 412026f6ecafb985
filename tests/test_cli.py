"""The command line: every bad input is one line ``mgvn: error: ...`` with exit status 2, before any work."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import mgvn.a3c
import mgvn.experiments as ex
from mgvn.__main__ import main
from mgvn.a3c import A3CConfig
from mgvn.a3c import train as real_train
from mgvn.resources import MAX_WORKERS_PER_CORE, check_training, env_bytes, human_bytes, machine_memory

from test_ai2thor import RING, make_dump, write

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def no_work(monkeypatch):
    """Training and grids are replaced by stand-ins that record what they were asked to do."""
    calls = []

    def run_one(cfg, out_dir, eval_frames=20_000, eval_episodes_per_goal=20, progress=False):
        calls.append(("run_one", cfg, eval_frames, eval_episodes_per_goal))
        path = Path(out_dir) / "result.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"final_eval": {}}))
        return path

    def run_grid(configs, out_dir, executor=None, eval_frames=20_000, eval_episodes_per_goal=20):
        calls.append(("run_grid", list(configs), executor, eval_frames, eval_episodes_per_goal))
        return []

    def train(*args, **kwargs):
        calls.append(("train",))
        raise AssertionError("training started")

    monkeypatch.setattr(ex, "run_one", run_one)
    monkeypatch.setattr(ex, "run_grid", run_grid)
    monkeypatch.setattr(mgvn.a3c, "train", train)
    return calls


def cli(argv, capsys) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``python -m mgvn *argv``, run in this process."""
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *words):
    assert rc == 2, (rc, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mgvn: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


BAD_ARGS = {
    "unknown scene": (["train", "--scene", "Nope"], ["'Nope'", "Bathroom"]),
    "zero frames": (["train", "--frames", "0"], ["--frames", "positive"]),
    "zero workers": (["train", "--workers", "0"], ["--workers"]),
    "negative lr": (["train", "--lr", "-1"], ["--lr", "-1"]),
    "NaN lr": (["train", "--lr", "nan"], ["--lr"]),
    "negative invdm weight": (["train", "--invdm-coef", "-2"], ["--invdm-coef"]),
    "negative seed": (["train", "--seed", "-1"], ["--seed"]),
    "negative eval frames": (["train", "--eval-frames", "-3"], ["--eval-frames", "-3"]),
    "zero checkpoint interval": (["train", "--checkpoint-every", "0"], ["--checkpoint-every"]),
    "non-integer goals": (["train", "--num-goals", "two"], ["--num-goals", "'two'"]),
    "evaluate negative frames": (["evaluate", "x.pt", "--frames", "-1"], ["--frames"]),
    "evaluate zero episodes": (["evaluate", "x.pt", "--episodes-per-goal", "0"], ["--episodes-per-goal"]),
    "fig6 zero seeds": (["fig6", "--seeds", "0"], ["--seeds"]),
    "fig6 frames miss a scene": (["fig6", "--frames", '{"Bedroom": 100}', "--scenes", "Bathroom"],
                                 ["--frames", "Bathroom"]),
    "fig6 frames a list": (["fig6", "--frames", "[1,2]"], ["--frames", "[1,2]"]),
    "fig6 frames zero": (["fig6", "--frames", '{"Bathroom": 0}', "--scenes", "Bathroom"], ["--frames"]),
    "fig6 frames unknown scene": (["fig6", "--frames", '{"Garage": 10}'], ["Garage"]),
    "fig6 unknown scene": (["fig6", "--scenes", "Garage"], ["--scenes", "'Garage'"]),
    "fig6 unknown method": (["fig6", "--methods", "a3c", "foo"], ["--methods", "'foo'"]),
    "fig6 goal count not a number": (["fig6", "--goals", "x"], ["--goals"]),
    "fig6 zero goals": (["fig6", "--goals", "0"], ["--goals"]),
    "fig6 more goals than candidates": (["fig6", "--goals", "100000", "--scenes", "Bathroom", "--seeds", "1"],
                                        ["--goals 100000", "Bathroom", "goal candidates"]),
    "fig6 zero eval episodes": (["fig6", "--eval-episodes-per-goal", "0"], ["--eval-episodes-per-goal"]),
    "fig6 ray address without ray": (["fig6", "--ray-address", "10.0.0.1:6379"], ["--ray-address"]),
    "fig6 unknown executor": (["fig6", "--executor", "slurm"], ["--executor"]),
    "fig7 frames for five scenes": (["fig7", "--frames", '{"5": 10}'], ["--frames", "'5'"]),
    "fig7 frames miss a number of scenes": (["fig7", "--frames", '{"4": 100}', "--scaling", "2"], ["--frames", "2"]),
    "fig7 scaling beyond the scenes": (["fig7", "--scaling", "5"], ["--scaling 5", "4 scenes"]),
    "fig7 unknown model": (["fig7", "--models", "triple"], ["--models", "'triple'"]),
    "fig7 too few environments for the scenes": (["fig7", "--workers", "1", "--envs-per-worker", "2"],
                                                 ["cannot cover 4 scenes"]),
    "fig7 no runs": (["fig7", "--goals", "--scaling"], ["no runs"]),
    "train multibranch without scenes": (["train", "--multibranch"], ["multibranch needs several scenes"]),
    "train scenes repeated": (["train", "--scenes", "Bathroom", "Bathroom"], ["must not repeat"]),
    "unknown command": (["fly"], ["fly"]),
    "no command": ([], ["required"]),
    "scene unknown category": (["scene", "Garage"], ["'Garage'"]),
}


@pytest.mark.parametrize("case", BAD_ARGS, ids=list(BAD_ARGS))
def test_bad_arguments_are_one_line_before_any_work(case, capsys, no_work, tmp_path):
    argv, words = BAD_ARGS[case]
    if argv and argv[0] in ("train", "fig6", "fig7"):
        argv = argv + ["--out", str(tmp_path / "out")]
    rc, _, err = cli(argv, capsys)
    assert_one_line_error(rc, err, *words)
    assert no_work == []


def test_subprocess_unknown_scene_prints_exactly_one_line():
    p = subprocess.run([sys.executable, "-m", "mgvn", "train", "--scene", "Nope"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("mgvn: error: ") and "'Nope'" in p.stderr, p.stderr


def test_debug_shows_the_traceback(capsys):
    argv = ["train", "--workers", "1", "--envs-per-worker", "1000000000"]
    with pytest.raises(ValueError, match="environments"):
        main(["--debug", *argv])
    with pytest.raises(ValueError, match="environments"):
        main([argv[0], "--debug", *argv[1:]])  # after the command, too


# ------------------------------------------------------------------ sizes the machine cannot hold

def test_a_billion_environments_refused_with_the_estimate_and_the_limit(capsys, no_work, tmp_path):
    rc, _, err = cli(["train", "--workers", "1", "--envs-per-worker", "1000000000", "--out", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, "1000000000 environments", "TiB", human_bytes(machine_memory()), "estimate")
    assert no_work == []


def test_frames_and_evaluation_sizes_with_a_memory_cost_refused(capsys, no_work, tmp_path):
    rc, _, err = cli(["train", "--workers", "1", "--frames", str(10 ** 15), "--out", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, str(10 ** 15), "frames", "estimate")
    rc, _, err = cli(["train", "--workers", "1", "--eval-frames", str(10 ** 13), "--out", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, "evaluation", "estimate")
    rc, _, err = cli(["fig6", "--seeds", "1", "--scenes", "Bathroom", "--envs-per-worker", str(10 ** 8),
                      "--out", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, "environments", "estimate")
    assert no_work == []


def test_workers_beyond_the_cores_refused(capsys, no_work, tmp_path):
    too_many = MAX_WORKERS_PER_CORE * (os.cpu_count() or 1) + 1
    rc, _, err = cli(["train", "--workers", str(too_many), "--out", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, f"{too_many} learner processes", "cores")
    rc, _, err = cli(["fig6", "--parallel", str(too_many), "--workers", "1", "--seeds", str(too_many),
                      "--scenes", "Bathroom",
                      "--out", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, "runs of", "cores")
    assert no_work == []


def test_normal_sizes_pass(capsys, no_work, tmp_path):
    for cfg in (A3CConfig(num_workers=2, envs_per_worker=8), A3CConfig(num_workers=1, envs_per_worker=16),
                A3CConfig(num_workers=2, envs_per_worker=8, total_frames=900_000)):
        check_training(cfg)
    assert 0.5 * 2 ** 20 < env_bytes() < 2 * 2 ** 20  # measured: about 1.0 MB per environment
    rc, out, err = cli(["train", "--workers", "2", "--envs-per-worker", "8", "--eval-frames", "500",
                        "--eval-episodes-per-goal", "3", "--out", str(tmp_path)], capsys)
    assert rc == 0 and "error" not in err and "wrote" in out
    (_, cfg, eval_frames, eval_eps), = no_work
    assert (cfg.num_workers, cfg.envs_per_worker, eval_frames, eval_eps) == (2, 8, 500, 3)


# ------------------------------------------------------------------ fig6 options

def test_fig6_passes_checkpoints_evaluation_and_executor_to_the_grid(capsys, no_work, tmp_path):
    rc, out, err = cli(["fig6", "--seeds", "2", "--scenes", "Bathroom", "--goals", "2", "--methods", "a3c",
                        "--frames", "3000", "--checkpoint-every", "1000", "--eval-frames", "700",
                        "--eval-episodes-per-goal", "4", "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    (_, cfgs, executor, eval_frames, eval_eps), = no_work
    assert len(cfgs) == 2 and {(c.total_frames, c.checkpoint_every) for c in cfgs} == {(3000, 1000)}
    assert (eval_frames, eval_eps) == (700, 4)
    assert hasattr(executor, "run_all")


def test_fig6_frames_per_scene_json(capsys, no_work, tmp_path):
    rc, _, err = cli(["fig6", "--seeds", "1", "--scenes", "Bathroom", "Bedroom", "--goals", "2", "--methods", "a3c",
                      "--frames", '{"Bathroom": 1000, "Bedroom": 2000}', "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    assert {(c.scene, c.total_frames) for c in no_work[0][1]} == {("Bathroom", 1000), ("Bedroom", 2000)}


def test_fig7_passes_its_grid_of_several_scenes_to_the_runner(capsys, no_work, tmp_path):
    rc, _, err = cli(["fig7", "--seeds", "1", "--goals", "2", "--scaling", "2", "--frames", '{"2": 3000, "4": 5000}',
                      "--checkpoint-every", "1000", "--eval-frames", "700", "--eval-episodes-per-goal", "4",
                      "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    (_, cfgs, executor, eval_frames, eval_eps), = no_work
    assert sorted((len(c.scenes), c.num_goals, c.multibranch, c.total_frames) for c in cfgs) == [
        (2, 4, False, 3000), (2, 4, True, 3000), (4, 2, False, 5000), (4, 2, True, 5000)]
    assert {c.checkpoint_every for c in cfgs} == {1000} and (eval_frames, eval_eps) == (700, 4)
    assert hasattr(executor, "run_all")


def test_fig7_methods_add_the_dqn_baselines(capsys, no_work, tmp_path):
    rc, _, err = cli(["fig7", "--seeds", "1", "--goals", "2", "--scaling", "--frames", "5000", "--methods", "invdm+mgcl",
                      "dqn", "dqn+her", "--checkpoint-every", "1000", "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    (_, cfgs, _, _, _), = no_work
    assert sorted((c.method, c.multibranch) for c in cfgs) == [("dqn", False), ("dqn+her", False),
                                                               ("invdm+mgcl", False), ("invdm+mgcl", True)]
    assert {c.checkpoint_every for c in cfgs} == {1000}
    rc, _, err = cli(["fig7", "--methods", "dqn", "--models", "multibranch", "--out", str(tmp_path)], capsys)
    assert rc == 2 and "no runs" in err, err


def test_fig7_defaults_to_the_frames_the_pilot_sized(capsys, no_work, tmp_path):
    from mgvn.experiments import FIG7_FRAMES

    rc, _, err = cli(["fig7", "--seeds", "1", "--models", "multibranch", "--out", str(tmp_path)], capsys)
    assert rc == 0 and "placeholders" not in err, err
    cfgs = no_work[0][1]
    assert {len(c.scenes): c.total_frames for c in cfgs} == FIG7_FRAMES == {1: 200_000, 2: 400_000, 3: 700_000,
                                                                            4: 900_000}
    assert {c.scenes for c in cfgs} == {("Bathroom",), ("Bathroom", "Bedroom"), ("Bathroom", "Bedroom", "Kitchen"),
                                        ("Bathroom", "Bedroom", "Kitchen", "LivingRoom")}


# ------------------------------------------------------------------ evaluate: files

@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A real checkpoint on a generated room, one on an imported dump, and the dump."""
    from mgvn.scenes import load_ai2thor_dump

    d = tmp_path_factory.mktemp("ckpt")
    dump = write(d / "ring_room.h5", make_dump(RING))
    scene = load_ai2thor_dump(dump)
    small = dict(num_goals=2, total_frames=40, num_workers=1, envs_per_worker=4, checkpoint_every=20)
    real_train(A3CConfig(scene=scene.name, **small), checkpoint=d / "ring.pt", progress=False, scene=scene)
    real_train(A3CConfig(scene="Bathroom", **small), checkpoint=d / "bath.pt", progress=False)
    return {"bath": d / "bath.pt", "ring": d / "ring.pt", "dump": dump}


def _no_weights_only_advice(err):
    assert "weights_only" not in err


def test_evaluate_names_a_missing_truncated_or_foreign_file(capsys, tmp_path, checkpoints):
    missing = tmp_path / "nowhere.pt"
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all\n" * 20)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.pt"
    data = checkpoints["bath"].read_bytes()
    truncated.write_bytes(data[:len(data) // 2])
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    bad_config = tmp_path / "bad_config.pt"
    torch.save({"model": {}, "config": "{not json"}, bad_config)
    for path, words in ((missing, ["no such"]), (junk, ["not a PyTorch checkpoint"]), (empty, ["empty"]),
                        (truncated, ["truncated"]), (foreign, ["not an mgvn training checkpoint", "weights"]),
                        (bad_config, ["config"])):
        rc, _, err = cli(["evaluate", str(path)], capsys)
        assert_one_line_error(rc, err, str(path), *words)
        _no_weights_only_advice(err)


def test_evaluate_refuses_what_is_not_a_regular_file_without_opening_it(capsys, tmp_path):
    fifo = tmp_path / "ckpt.fifo"
    os.mkfifo(fifo)
    old = signal.signal(signal.SIGALRM, lambda *_: pytest.fail("evaluate opened the FIFO and hung"))
    signal.alarm(20)
    try:
        rc, _, err = cli(["evaluate", str(fifo)], capsys)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert_one_line_error(rc, err, str(fifo), "FIFO")
    rc, _, err = cli(["evaluate", str(tmp_path)], capsys)
    assert_one_line_error(rc, err, str(tmp_path), "directory")


def test_evaluate_a_checkpoint_of_an_imported_scene(capsys, checkpoints):
    rc, _, err = cli(["evaluate", str(checkpoints["ring"]), "--frames", "200"], capsys)
    assert_one_line_error(rc, err, "'ring_room'", "--scene-file")
    rc, out, err = cli(["evaluate", str(checkpoints["ring"]), "--scene-file", str(checkpoints["dump"]),
                        "--frames", "200", "--episodes-per-goal", "2"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert r["greedy"]["episodes"] == 2 * 2 and "episodes_per_2000_frames" in r["oracle"]
    rc, _, err = cli(["evaluate", str(checkpoints["ring"]), "--scene-file", str(checkpoints["bath"])], capsys)
    assert_one_line_error(rc, err, str(checkpoints["bath"]), "HDF5")


def test_evaluate_a_checkpoint_of_a_generated_room(capsys, checkpoints):
    rc, out, err = cli(["evaluate", str(checkpoints["bath"]), "--frames", "200", "--episodes-per-goal", "1"], capsys)
    assert rc == 0, err
    assert json.loads(out)["greedy"]["episodes"] == 2


def test_out_that_is_a_file_refused(capsys, no_work, tmp_path):
    f = tmp_path / "a_file"
    f.write_text("")
    for cmd in ("train", "fig6", "diagnose"):
        rc, _, err = cli([cmd, "--out", str(f)], capsys)
        assert_one_line_error(rc, err, "--out", str(f), "not a directory")
    assert no_work == []


def test_gradient_trace_needs_one_synchronous_learner_and_unknown_update_is_refused(capsys, no_work):
    rc, _, err = cli(["diagnose", "--gradients", "--workers", "2"], capsys)
    assert_one_line_error(rc, err, "--workers 1")
    rc, _, err = cli(["fig6", "--invdm-update", "summed"], capsys)
    assert rc == 2 and "invalid choice: 'summed'" in err
    assert no_work == []


def test_fig8_passes_its_grid_of_room_counts_and_models_to_the_runner(capsys, no_work, tmp_path):
    from mgvn.experiments import FIG8_FRAMES

    rc, _, err = cli(["fig8", "--seeds", "2", "--rooms", "4", "8", "--methods", "gen-a3c", "gen-a3c+loop+mapper",
                      "--frames", '{"4": 3000, "8": 6000}', "--eval-frames", "700", "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    (_, cfgs, _, eval_frames, _), = no_work
    assert sorted((c.rooms, c.method, c.seed, c.total_frames) for c in cfgs) == sorted(
        (k, m, s, 3000 * k // 4) for k in (4, 8) for m in ("gen-a3c", "gen-a3c+loop+mapper") for s in (0, 1))
    assert eval_frames == 700
    # the grid's defaults (mgvn.experiments: FIG8_MGCL, FIG8_ENVS); --no-mgcl and --envs give the paper's plain models
    assert all(c.mgcl and c.envs == 64 for c in cfgs)
    no_work.clear()
    rc, _, err = cli(["fig8", "--seeds", "1", "--frames", "3000", "--no-mgcl", "--envs", "16",
                      "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    (_, cfgs, *_), = no_work
    assert sorted({c.rooms for c in cfgs}) == sorted(FIG8_FRAMES)  # the numbers of rooms with a default F(k)
    assert len(cfgs) == 5 * len(FIG8_FRAMES)
    assert all(not c.mgcl and c.envs == 16 for c in cfgs)


@pytest.mark.parametrize("args, message", [
    (["--rooms", "16", "--envs", "8", "--frames", "1000"], "cannot cover 16 rooms"),
    (["--rooms", "4", "16"], "--rooms 16: no default frames"),  # FIG8_FRAMES without 16 (monkeypatched below)
    (["--frames", '{"4": 1000}', "--rooms", "4", "8"], "no frames for 8"),
    (["--frames", '{"four": 1000}'], "number of rooms"),
    (["--methods", "a3c"], "invalid choice"),
])
def test_fig8_refuses_bad_arguments_in_one_line(args, message, capsys, no_work, tmp_path, monkeypatch):
    import mgvn.experiments

    monkeypatch.setattr(mgvn.experiments, "FIG8_FRAMES",
                        {k: f for k, f in mgvn.experiments.FIG8_FRAMES.items() if k != 16})  # 16 without its pilot's F
    rc, _, err = cli(["fig8", "--out", str(tmp_path), *args], capsys)
    assert rc == 2 and message in err, err
    assert no_work == []
