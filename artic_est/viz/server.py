"""A MeshCat server process, started here or joined at a ZeroMQ address, and a probe for one.

meshcat-python 0.3.2's `Visualizer.close()` raises: `MeshcatServer.close()` terminates the server
process itself (also at exit).
"""

from __future__ import annotations

import atexit
import contextlib
import io
import os
import threading
import warnings
from typing import Any

from ..errors import ArticError

JOIN_TIMEOUT_S = 5.0
"""How long a server given by its zmq_url has to answer [s]."""
REPLY_TIMEOUT_MS = 10000
"""How long a drawing command may wait for the server's reply [ms]."""
NICENESS = 10
"""Scheduling niceness of the display process and of a MeshCat server started here (lower priority)."""


def _drain(stream) -> None:
    """Read and discard a pipe (the server's output) so the server never blocks on a full pipe."""
    threading.Thread(target=lambda: [None for _ in iter(stream.readline, b"")], daemon=True).start()


def probe_server(zmq_url: str, timeout_s: float = JOIN_TIMEOUT_S) -> str:
    """The web URL of the MeshCat server at zmq_url, or ArticError if none answers within timeout_s."""
    import zmq

    context: zmq.Context[zmq.Socket[bytes]] = zmq.Context.instance()
    socket = context.socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    try:
        socket.connect(zmq_url)
        socket.send(b"url")
        if not socket.poll(int(timeout_s * 1000)):
            raise ArticError(
                f"zmq_url: no MeshCat server answers at {zmq_url} within {timeout_s:g} s; "
                "start one with `meshcat-server` (it prints its zmq_url) or give no `zmq_url` to start one"
            )
        return socket.recv().decode("utf-8")
    except zmq.ZMQError as error:
        raise ArticError(f"zmq_url: {zmq_url!r} is not a ZeroMQ address ({error}); write e.g. tcp://127.0.0.1:6000") from None
    finally:
        socket.close(linger=0)


class MeshcatServer:
    """A MeshCat server: started here (its own subprocess, ended by `close()` and at exit) or joined.

    Args:
        zmq_url: Join the server at this ZeroMQ address (e.g. tcp://127.0.0.1:6000); None starts one.

    Attributes:
        visualizer: meshcat.Visualizer connected to the server.
        zmq_url: The server's ZeroMQ address.
        web_url: The page to open in a browser.
        process: The server subprocess when started here, else None.
    """

    def __init__(self, zmq_url: str | None = None) -> None:
        import zmq

        with warnings.catch_warnings():  # meshcat 0.3.2 imports zmq.eventloop.ioloop, deprecated
            warnings.simplefilter("ignore", DeprecationWarning)
            import meshcat

        if zmq_url is not None:
            probe_server(zmq_url)
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL itself
            self.visualizer = meshcat.Visualizer(zmq_url=zmq_url)
        window = self.visualizer.window
        window.zmq_socket.setsockopt(zmq.RCVTIMEO, REPLY_TIMEOUT_MS)
        self.process = window.server_proc
        if self.process is not None:
            _drain(self.process.stdout)
            _drain(self.process.stderr)
            with contextlib.suppress(OSError):  # a viewer is best effort: the filter comes first
                os.setpriority(os.PRIO_PROCESS, self.process.pid, NICENESS)
        self.zmq_url: str = window.zmq_url
        self.web_url: str = window.web_url
        atexit.register(self.close)

    @property
    def running(self) -> bool:
        """True while the server answers (a joined server is assumed to)."""
        return self.process is None or self.process.poll() is None

    def close(self) -> None:
        """Terminate the server process if started here (meshcat 0.3.2's close() raises); idempotent."""
        process, self.process = self.process, None
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=3)
            except Exception:  # noqa: BLE001 - any failure to stop politely: kill it
                process.kill()
                process.wait(timeout=3)
        with contextlib.suppress(Exception):
            self.visualizer.window.zmq_socket.close(linger=0)
        atexit.unregister(self.close)

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
