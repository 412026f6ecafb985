"""The Ray executor on a private local Ray of 2 CPUs: a grid, a killed worker, a killed and restarted driver."""

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[cluster]')")

from mgvn.a3c import A3CConfig  # noqa: E402
from mgvn.runner import RayExecutor, claim_state, read_events, run_grid, run_name  # noqa: E402

pytestmark = pytest.mark.ray
ROOT = Path(__file__).resolve().parent.parent
EVAL = dict(eval_frames=400, eval_episodes_per_goal=2)


def tiny(method="a3c", seed=0, frames=1000):
    return A3CConfig(scene="Bathroom", num_goals=2, method=method, seed=seed, total_frames=frames, num_workers=1,
                     envs_per_worker=4, checkpoint_every=500)


def count(events, run, event):
    return sum(e["run"] == run and e["event"] == event for e in events)


@pytest.fixture(scope="module")
def executor():
    ex = RayExecutor(num_cpus=2, max_retries=2)
    yield ex
    ex.close()


def _listening(pids: set[int]) -> list[str]:
    """Local addresses on which the given processes listen (from ``ss -ltnp``)."""
    out = subprocess.run(["ss", "-ltnp"], capture_output=True, text=True).stdout.splitlines()
    return [line.split()[3] for line in out[1:] if any(f"pid={p}," in line for p in pids)]


def test_a_grid_runs_one_task_per_run_on_a_loopback_only_local_ray(executor, tmp_path, capsys):
    cfgs = [tiny(m) for m in ("a3c", "mgcl", "invdm")]
    t0 = time.time()
    paths = run_grid(cfgs, tmp_path, executor, **EVAL)
    assert all(Path(p).exists() for p in paths) and time.time() - t0 < 60
    events = read_events(tmp_path)
    for c in cfgs:
        assert count(events, run_name(c), "start") == 1 and count(events, run_name(c), "finish") == 1
    assert os.getpid() not in {int(e["owner"].split(":")[1]) for e in events}  # trained in Ray workers
    assert "grid: 3/3 done" in capsys.readouterr().err
    if shutil.which("ss"):
        node = ray._private.worker.global_worker.node
        pids = {p.process.pid for ps in node.all_processes.values() for p in ps if p.process is not None}
        addrs = _listening(pids | {int(e["owner"].split(":")[1]) for e in events})
        assert addrs, "found none of Ray's listening sockets"
        assert all(a.startswith(("127.0.0.1:", "[::ffff:127.0.0.1]:", "[::1]:")) for a in addrs), addrs


def test_a_killed_worker_is_retried_and_resumes_from_its_checkpoint(executor, tmp_path):
    victim = tiny("mgcl", frames=3000)
    cfgs = [tiny("a3c"), victim]
    name, killed = run_name(victim), []

    def kill_after_first_checkpoint():
        deadline = time.time() + 60
        while time.time() < deadline and not (tmp_path / "checkpoints" / f"{name}.pt").exists():
            time.sleep(0.05)
        st = claim_state(tmp_path, name)
        pid = int(st.info["owner"]["pid"])
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    threading.Thread(target=kill_after_first_checkpoint, daemon=True).start()
    run_grid(cfgs, tmp_path, executor, **EVAL)
    assert killed, "the worker was not found"
    events = read_events(tmp_path)
    for c in cfgs:
        assert (tmp_path / f"{run_name(c)}.json").exists() and count(events, run_name(c), "finish") == 1
    starts = [e for e in events if e["run"] == name and e["event"] == "start"]
    assert len(starts) == 2 and starts[0]["resume_frames"] == 0 and starts[1]["resume_frames"] >= 500
    takeover = [e for e in events if e["run"] == name and e["event"] == "takeover"]
    assert len(takeover) == 1 and f"process {killed[0]} on this host is gone" in takeover[0]["reason"]
    assert count(events, run_name(cfgs[0]), "start") == 1


DRIVER = textwrap.dedent("""
    import sys
    from mgvn.a3c import A3CConfig
    from mgvn.runner import RayExecutor, run_grid
    cfgs = [A3CConfig(scene="Bathroom", num_goals=2, method=m, total_frames=f, num_workers=1, envs_per_worker=4,
                      checkpoint_every=500) for m, f in (("a3c", 1000), ("mgcl", 3000), ("invdm", 3000))]
    run_grid(cfgs, sys.argv[1], RayExecutor(num_cpus=2, temp_dir=sys.argv[2]), eval_frames=400,
             eval_episodes_per_goal=2)
""")


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            children.setdefault(int(stat[stat.rindex(")") + 2:].split()[1]), []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def test_a_killed_and_restarted_driver_finishes_the_grid_without_repeating_a_run(tmp_path):
    ray_tmp = tempfile.mkdtemp(prefix="mgvn-ray-")  # short: Ray's socket paths must stay under 108 characters
    names = [f"Bathroom-s0_2goals_{m}_seed0" for m in ("a3c", "mgcl", "invdm")]
    try:
        cmd = [sys.executable, "-c", DRIVER, str(tmp_path), ray_tmp]
        first = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 90
        while time.time() < deadline and not (
                (tmp_path / f"{names[0]}.json").exists()
                and any((tmp_path / "checkpoints" / f"{n}.pt").exists() for n in names[1:])):
            time.sleep(0.1)
        assert first.poll() is None, first.stderr.read()[-2000:]
        tree = _descendants(first.pid)
        first.kill()
        first.wait()
        time.sleep(3)  # Ray's own processes notice the driver is gone
        for pid in tree:  # what of the killed driver's Ray is still running (its agents)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        done_first = {n for n in names if (tmp_path / f"{n}.json").exists()}
        assert names[0] in done_first and len(done_first) < 3
        second = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert second.returncode == 0, second.stderr[-2000:]
        events = read_events(tmp_path)
        for n in names:
            assert (tmp_path / f"{n}.json").exists() and count(events, n, "finish") == 1, n
        for n in done_first:
            assert count(events, n, "start") == 1  # not repeated
        restarted = [n for n in names if n not in done_first and count(events, n, "start") == 2]
        assert restarted and all(count(events, n, "takeover") == 1 for n in restarted)
        assert any(e["event"] == "start" and e["resume_frames"] >= 500 for n in restarted for e in events
                   if e["run"] == n)
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
