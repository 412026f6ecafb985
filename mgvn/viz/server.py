"""One meshcat server per kernel: on loopback only, started lazily, gone with its kernel.

meshcat 0.3.2's own ``Visualizer()`` starts ``meshcat.servers.zmqserver`` whose
web server listens on every interface (tornado's ``app.listen(port)`` with no
address) and whose only cleanup is an ``atexit`` hook, so a kernel killed by
SIGKILL or SIGTERM leaves the server running. This module starts the same
bridge itself (``python -m mgvn.viz.server --parent-pid PID``) with

- the web server bound to ``127.0.0.1`` (the ZeroMQ socket already binds
  ``tcp://127.0.0.1``);
- two guards against orphans: ``PR_SET_PDEATHSIG`` (Linux: the kernel sends the
  child SIGTERM when its parent dies) and a watcher thread in the child that
  exits as soon as its parent pid changes (any POSIX system, and the case where
  the thread that forked it ends before the process does);
- :func:`shutdown`, also registered with ``atexit``, for a clean stop.

Nothing is started until a live viewer is asked for (:func:`get_server`);
building a scene and embedding it statically needs no server at all (see
:mod:`mgvn.viz.meshcat_scene`).

Loopback only means the live viewer opens in a browser on the kernel's machine.
For a kernel on another machine, forward the port (``ssh -L 7000:127.0.0.1:7000``)
or use the static embed, which needs no server. There is one server, so every
live iframe of a kernel shows the scene shown last.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

HOST = "127.0.0.1"
START_TIMEOUT_S = 30.0
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>

__all__ = ["HOST", "MeshcatServer", "get_server", "running_server", "shutdown", "live_window"]


@dataclass
class MeshcatServer:
    """A running meshcat bridge: its process and where it listens."""

    proc: subprocess.Popen
    zmq_url: str
    web_url: str

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self, timeout: float = 3.0) -> None:
        """SIGTERM, then SIGKILL after ``timeout`` seconds; waits for the process."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()


_SERVER: MeshcatServer | None = None
_LOCK = threading.Lock()
_LIVE_WINDOW = None


def _set_pdeathsig() -> None:
    """In the forked child, before exec: ask Linux for SIGTERM when the parent thread dies."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the watcher thread in the child suffices
        pass


def _start() -> MeshcatServer:
    package_root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([package_root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    cmd = [sys.executable, "-u", "-m", "mgvn.viz.server", "--parent-pid", str(os.getpid())]
    # PR_SET_PDEATHSIG fires when the *thread* that forked the child exits; only use it
    # from the main thread, whose end is the process's end (a kernel runs cells there).
    on_main = threading.current_thread() is threading.main_thread()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            env=env, start_new_session=True,  # an interrupted cell must not kill the server
                            preexec_fn=_set_pdeathsig if on_main and sys.platform.startswith("linux") else None)
    urls: dict[str, str] = {}
    deadline = time.monotonic() + START_TIMEOUT_S

    def read_urls():
        for raw in proc.stdout:
            line = raw.decode("utf-8", "replace").strip()
            for key in ("zmq_url", "web_url"):
                if line.startswith(key + "="):
                    urls[key] = line.split("=", 1)[1]
        # keep draining stdout until the child exits, so it never blocks on a full pipe

    reader = threading.Thread(target=read_urls, name="meshcat-server-stdout", daemon=True)
    reader.start()
    while len(urls) < 2:
        if proc.poll() is not None:
            raise RuntimeError(f"the meshcat server exited during start-up with code {proc.returncode}")
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise RuntimeError(f"the meshcat server did not report its URLs within {START_TIMEOUT_S:.0f} s")
        time.sleep(0.02)
    return MeshcatServer(proc, urls["zmq_url"], urls["web_url"])


def get_server() -> MeshcatServer:
    """This process's meshcat server, started on first use (about half a second)."""
    global _SERVER, _LIVE_WINDOW
    with _LOCK:
        if _SERVER is None or not _SERVER.alive():
            _SERVER = _start()
            _LIVE_WINDOW = None
        return _SERVER


def running_server() -> MeshcatServer | None:
    """The server if one was started and is still running, else ``None`` (starts nothing)."""
    return _SERVER if _SERVER is not None and _SERVER.alive() else None


def live_window():
    """A ``meshcat.visualizer.ViewerWindow`` connected to this process's server (one per process)."""
    global _LIVE_WINDOW
    server = get_server()
    with _LOCK:
        if _LIVE_WINDOW is None:
            from meshcat.visualizer import ViewerWindow

            window = ViewerWindow.__new__(ViewerWindow)  # its __init__ prints the URL; we set the fields
            window.server_proc = None
            window.zmq_url = server.zmq_url
            window.web_url = server.web_url
            window.connect_zmq()
            _LIVE_WINDOW = window
        return _LIVE_WINDOW


def shutdown() -> None:
    """Stop this process's server, if any (registered with ``atexit``)."""
    global _SERVER, _LIVE_WINDOW
    with _LOCK:
        if _LIVE_WINDOW is not None:
            _LIVE_WINDOW.zmq_socket.close(linger=0)
            _LIVE_WINDOW = None
        if _SERVER is not None:
            _SERVER.close()
            _SERVER = None


atexit.register(shutdown)


# ------------------------------------------------------------------------- the child

def _watch_parent(parent_pid: int, period: float = 0.25) -> None:
    """Exit the server process as soon as the process that started it is gone."""
    while True:
        if os.getppid() != parent_pid:  # reparented: the parent died
            os._exit(0)
        time.sleep(period)


def _serve(parent_pid: int) -> None:
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LoopbackBridge(ZMQWebSocketBridge):
        """meshcat's bridge with its web server bound to ``HOST`` instead of every interface."""

        def make_app(self):
            app = super().make_app()
            listen = app.listen
            app.listen = lambda port, **kwargs: listen(port, address=HOST, **kwargs)
            return app

    if os.getppid() != parent_pid:  # the parent died before we got here
        return
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="parent-watch", daemon=True).start()
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    bridge = LoopbackBridge(host=HOST)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description="A meshcat server on 127.0.0.1 that exits with its parent.")
    parser.add_argument("--parent-pid", type=int, required=True)
    args = parser.parse_args(argv)
    _serve(args.parent_pid)


if __name__ == "__main__":
    main()
