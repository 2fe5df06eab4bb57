"""`LiveView`: a live display in its own process, fed from the filter's thread through a latest-value slot."""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing as mp
import os
import signal
import sys
import time as wallclock
from typing import Any

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import ArticError
from .playback import DISPLAY_HZ, _Pacer
from .scene import Scene
from .server import NICENESS, MeshcatServer

Array = npt.NDArray[np.float64]

STARTUP_TIMEOUT_S = 120.0
"""How long LiveView waits for its display process to start (imports, numba cache) [s]."""


class _Slot:
    """The latest-value slot's layout in a shared float64 array.

    [counter, drawn, time, full_cov flag, q (nq), frame (3M), gated (M), cov (nv·nv) or q_std (nv)]
    """

    def __init__(self, nq: int, nv: int, m: int) -> None:
        self.nq, self.nv, self.m = nq, nv, m
        self.size = 4 + nq + 3 * m + m + nv * nv

    def views(self, buffer: Array) -> tuple[Array, Array, Array, Array]:
        a = 4
        q = buffer[a : a + self.nq]
        a += self.nq
        frame = buffer[a : a + 3 * self.m].reshape(self.m, 3)
        a += 3 * self.m
        gated = buffer[a : a + self.m]
        a += self.m
        cov = buffer[a : a + self.nv * self.nv]
        return q, frame, gated, cov


def _display_main(config, p, zmq_url, raw, lock, stop, conn, rate_hz, root) -> None:  # pragma: no cover - child process
    """The display process: a Scene joined to the parent's server, drawing the slot at <= rate_hz."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the parent, which stops us
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    with contextlib.suppress(OSError):
        os.nice(NICENESS)  # drawing is best effort: the filter's process comes first
    try:
        model = MarkerModel(config, p)
        scene = Scene(model, MeshcatServer(zmq_url), root=root)
    except BaseException as error:  # noqa: BLE001 - report any start-up failure to the parent
        conn.send(("error", f"{type(error).__name__}: {error}"))
        return
    conn.send(("ready", scene.url))
    slot = _Slot(model.nq, model.nv, model.n_markers)
    buffer = np.frombuffer(raw, dtype=np.float64)
    local = np.empty_like(buffer)
    q, frame, gated, cov = slot.views(local)
    pacer = _Pacer(rate_hz)
    last = 0.0
    try:
        while not stop.is_set():
            pacer.wait(stop)
            with lock:
                if buffer[0] == last:
                    continue
                local[:] = buffer
            last = local[0]
            nv = model.nv
            cov_qq = cov.reshape(nv, nv) if local[3] else np.diag(cov[:nv] ** 2)
            scene.show(q, frame, gated > 0.5, cov_qq)
            buffer[1] += 1  # frames drawn (only this process writes it)
    except ArticError as error:
        print(f"error: display: {error}", file=sys.stderr)
    finally:
        scene.close()
        scene.server.close()


class LiveView:
    """A live MeshCat display fed by `publish()` from the filter's thread, drawing in its own process.

    Args:
        model: The tracked model (its config and current parameters are sent to the display process).
        server: Draw on this running server (left running by `close()`); None starts one (or joins
            zmq_url) that `close()` ends (also at exit).
        zmq_url: Join this MeshCat server when no server is given.
        rate_hz: Display rate [Hz], at most 60.
        root: Name of the scene's root node under /meshcat.
    """

    def __init__(
        self,
        model: MarkerModel,
        server: MeshcatServer | None = None,
        zmq_url: str | None = None,
        rate_hz: float = DISPLAY_HZ,
        root: str = "artic_est",
    ) -> None:
        if not 0 < rate_hz <= DISPLAY_HZ:
            raise ArticError(f"display rate {rate_hz} Hz is not in (0, {DISPLAY_HZ:g}] Hz")
        self._own_server = server is None
        self.server = server if server is not None else MeshcatServer(zmq_url)
        self._slot = _Slot(model.nq, model.nv, model.n_markers)
        context = mp.get_context("spawn")  # fork is unsafe with ZeroMQ and numba threads
        self._raw = context.RawArray("d", self._slot.size)
        self._lock = context.Lock()
        self._stop = context.Event()
        self._buffer = np.frombuffer(self._raw, dtype=np.float64)
        self._q, self._frame, self._gated, self._cov = self._slot.views(self._buffer)
        self._cov_matrix = self._cov.reshape(model.nv, model.nv)
        self._min_interval = 0.5 / rate_hz  # twice the display rate: a shown frame is <= 1/(2 rate) old
        self._last_write = -np.inf
        self._pending: tuple[Any, npt.ArrayLike | None, Array | None] | None = None  # (estimate, frame, cov_qq)
        self._nv = model.nv
        receive, send = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_display_main,
            args=(model.config, model.p.copy(), self.server.zmq_url, self._raw, self._lock, self._stop, send, rate_hz, root),
            daemon=True,
            name="artic-est display",
        )
        self._process.start()
        send.close()
        try:
            if not receive.poll(STARTUP_TIMEOUT_S):
                raise ArticError(f"the display process did not start within {STARTUP_TIMEOUT_S:g} s")
            status, message = receive.recv()
        except EOFError:
            status, message = "error", "the display process exited while starting"
        except BaseException:
            self.close()
            raise
        finally:
            receive.close()
        if status != "ready":
            self.close()
            raise ArticError(f"the live display: {message}")
        self.url: str = message
        atexit.register(self.close)

    @property
    def frames_drawn(self) -> int:
        """Frames the display process has drawn so far."""
        return int(self._buffer[1])

    def publish(self, estimate, frame: npt.ArrayLike | None = None, cov_qq: Array | None = None) -> None:
        """Offer the newest estimate to the display; never waits, drops what the display cannot take.

        Args:
            estimate: An `ekf.Estimate` (q, q_std, gated are read).
            frame: The marker frame (M, 3) [m] it was computed from, NaN = missing.
            cov_qq: The filter's q covariance (nv, nv) (e.g. `estimate.q_cov`); None uses diag(q_std²).
        """
        now = wallclock.perf_counter()
        if now - self._last_write < self._min_interval:
            self._pending = (estimate, frame, cov_qq)  # written by close() if it is the last one
            return
        self._write(estimate, frame, cov_qq, now)

    def _write(self, estimate, frame, cov_qq, now: float, block: bool = False) -> None:
        if not self._lock.acquire(block):  # the display is copying the slot: drop this one
            self._pending = (estimate, frame, cov_qq)
            return
        try:
            buffer, nv = self._buffer, self._nv
            buffer[2] = estimate.time
            self._q[:] = estimate.q
            if frame is None:
                self._frame[:] = np.nan
            else:
                self._frame[:] = frame
            self._gated[:] = estimate.gated
            if cov_qq is None:
                buffer[3] = 0.0
                self._cov[:nv] = estimate.q_std
            else:
                buffer[3] = 1.0
                self._cov_matrix[:] = cov_qq[:nv, :nv]
            buffer[0] += 1
        finally:
            self._lock.release()
        self._last_write = now
        self._pending = None

    def close(self, linger_s: float = 0.1) -> None:
        """Show the last estimate, stop the display process and end the server; idempotent."""
        process = getattr(self, "_process", None)
        if process is not None and process.is_alive() and self._pending is not None:
            self._write(*self._pending, wallclock.perf_counter(), block=True)
            wallclock.sleep(linger_s)
        self._stop.set()
        if process is not None:
            process.join(timeout=5)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5)
        if self._own_server:
            self.server.close()
        atexit.unregister(self.close)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
