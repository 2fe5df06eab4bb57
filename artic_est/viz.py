"""MeshCat scene of a MarkerModel: the body, measured and estimated markers, the fingertip uncertainty.

What is drawn (under `/meshcat/<root>`):

* **The body.** The URDF's visual meshes and primitives where it has any (through Pinocchio's
  `MeshcatVisualizer`), else capsules: a cylinder with spheres at its ends between consecutive
  joint origins, and from each leaf joint to its markers. Colour `COLORS["body"]`.
* **Markers.** Estimated (the model's markers at the estimate q): `COLORS["estimated"]`, or
  `COLORS["missing"]` when the marker is missing from the frame. Measured: `COLORS["measured"]`, or
  `COLORS["gated"]` when the filter's gate rejected it; hidden when missing.
* **Uncertainty.** A 2σ ellipsoid (each principal semi-axis is 2 standard deviations) at the
  fingertip (the distal-most marker: deepest in the kinematic tree, then farthest from the root),
  from the position covariance J P_qq Jᵀ, J the marker's LOCAL_WORLD_ALIGNED Jacobian (3, nv).
  `LiveView` passes the filter's full P_qq when given one, else diag(q_std²).
* **Labels** (`Scene(..., labels=True)`): joint, root-link and marker names as text sprites.

Drawing never runs on the filter's path. `LiveView` draws in its own process (Python's GIL) at
<= 60 Hz from a latest-value slot in shared memory: the filter writes the newest estimate (a few
array copies, skipped when written less than 1/(2·rate) s ago, never waiting for the display) and
moves on; frames in between are dropped, never queued.

meshcat-python 0.3.2's `Visualizer.close()` raises and `get_image()` blocks without a browser:
`MeshcatServer.close()` terminates the server process itself (also at exit), and nothing here
calls `get_image`. Hidden nodes are scaled to ~0 by their transform rather than toggled with
`set_property("visible")`, because the server keeps every property command ever sent.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import multiprocessing as mp
import os
import signal
import sys
import threading
import time as wallclock
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from .errors import ArticError
from .model import MarkerModel

Array = npt.NDArray[np.float64]

COLORS = {
    "body": 0xE07B39,  # orange-brown: far from the blue MeshCat background
    "joint": 0xB5562A,
    "estimated": 0x1F77B4,  # blue
    "missing": 0x9A9A9A,  # grey
    "measured": 0x2CA02C,  # green
    "gated": 0xD62728,  # red
    "uncertainty": 0xFFD23F,  # yellow, translucent
}
"""Colours (0xRRGGBB) of the scene's parts."""
DISPLAY_HZ = 60.0
"""Highest display rate [Hz]."""
SIGMA_SCALE = 2.0
"""The uncertainty ellipsoid's semi-axes in standard deviations."""
JOIN_TIMEOUT_S = 5.0
"""How long a server given by --zmq-url has to answer [s]."""
REPLY_TIMEOUT_MS = 10000
"""How long a drawing command may wait for the server's reply [ms]."""
STARTUP_TIMEOUT_S = 120.0
"""How long LiveView waits for its display process to start (imports, numba cache) [s]."""
NICENESS = 10
"""Scheduling niceness of the display process and of a MeshCat server started here (lower priority)."""
UNBOUNDED_SWEEP = {"rad": 1.0, "m": 0.05}
"""Half-range a preview sweeps for a joint without limits, [rad] or [m]."""

_HIDDEN = np.diag([1e-9, 1e-9, 1e-9, 1.0])
_SHOWN = np.eye(4)


def _translation(p: npt.ArrayLike) -> Array:
    """4x4 homogeneous translation by p (3,) [m]."""
    out = np.eye(4)
    out[:3, 3] = p
    return out


def _y_to(direction: Array) -> Array:
    """A rotation (3, 3) taking the +y axis (three.js cylinders) onto `direction` (3,)."""
    u = direction / np.linalg.norm(direction)
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), u).matrix()


def _msgpack_str(text: str) -> bytes:
    data = text.encode("utf-8")
    if len(data) < 32:
        return bytes([0xA0 | len(data)]) + data
    return (b"\xd9" + bytes([len(data)]) if len(data) < 256 else b"\xda" + len(data).to_bytes(2, "big")) + data


_FLOAT64 = np.zeros((16, 9), np.uint8)
_FLOAT64[:, 0] = 0xCB  # msgpack float 64 marker


def _pack_set_transform(path: str, matrix: Array) -> bytes:
    """MeshCat's set_transform command, msgpack-encoded as meshcat-python's umsgpack would (10x faster).

    {"type": "set_transform", "path": path, "matrix": 16 float64, column-major}.
    """
    floats = _FLOAT64.copy()
    floats[:, 1:] = np.ascontiguousarray(matrix.T, dtype=">f8").reshape(16, 1).view(np.uint8)
    return b"".join(
        (b"\x83", _msgpack_str("type"), _msgpack_str("set_transform"), _msgpack_str("path"), _msgpack_str(path),
         _msgpack_str("matrix"), b"\xdc\x00\x10", floats.tobytes())
    )  # fmt: skip


def fingertip_marker(model: MarkerModel) -> int:
    """Index of the distal-most marker: deepest parent joint in the tree, then farthest from the root."""
    pm = model.pin_model
    positions = model.positions(model.neutral())
    root = model.base_pose().translation if not model.floating else model.neutral()[:3]
    depth = []
    for marker in model.config.markers:
        joint = pm.frames[pm.getFrameId(marker.link, pin.BODY)].parentJoint
        depth.append(len(pm.supports[int(joint)]))
    distance = np.linalg.norm(positions - root, axis=1)
    return int(max(range(model.n_markers), key=lambda i: (depth[i], distance[i])))


def position_covariance(jacobian: Array, cov_qq: Array) -> Array:
    """Covariance (3, 3) [m²] of a point whose Jacobian (3, nv) maps the q covariance (nv, nv)."""
    return jacobian @ cov_qq @ jacobian.T


def ellipsoid_transform(center: Array, cov: Array, n_sigma: float = SIGMA_SCALE) -> Array:
    """4x4 transform taking a unit sphere onto the n_sigma ellipsoid of a 3D covariance [m²] at center [m]."""
    eigenvalues, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    radii = n_sigma * np.sqrt(np.clip(eigenvalues, 1e-12, None))
    out = np.eye(4)
    out[:3, :3] = vectors * radii  # R · diag(radii)
    out[:3, 3] = center
    return out


# the server -----------------------------------------------------------------------------------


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
                f"--zmq-url: no MeshCat server answers at {zmq_url} within {timeout_s:g} s; "
                "start one with `meshcat-server` (it prints its zmq_url) or drop --zmq-url to start one"
            )
        return socket.recv().decode("utf-8")
    except zmq.ZMQError as error:
        raise ArticError(f"--zmq-url: {zmq_url!r} is not a ZeroMQ address ({error}); write e.g. tcp://127.0.0.1:6000") from None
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


# the scene ------------------------------------------------------------------------------------


def _text_sprite(text: str, size_m: float):
    """A MeshCat object showing `text` on a camera-facing sprite size_m [m] wide (three.js Sprite)."""
    import meshcat.geometry as mg

    class TextTexture(mg.Texture):  # the viewer draws "_text" textures on a canvas
        def lower(self, object_data):
            return {"uuid": self.uuid, "type": "_text", "text": text, "font_size": 64, "font_face": "sans-serif"}

    class SpriteMaterial(mg.GenericMaterial):
        _type = "SpriteMaterial"

    class Sprite(mg.Object):
        _type = "Sprite"

    geometry = mg.Box([size_m, size_m, size_m])  # ignored by three.js for a Sprite
    geometry.intrinsic_transform = lambda: np.diag([size_m, size_m, 1.0, 1.0])
    return Sprite(geometry, SpriteMaterial(map=TextTexture(), transparent=True, color=0xFFFFFF))


class Scene:
    """A MarkerModel drawn in MeshCat.

    Args:
        model: The body (calibrated or not); `show` runs its kinematics.
        server: A running MeshcatServer; None starts one (or joins zmq_url) that `close()` ends.
        zmq_url: Join the server at this address when no server is given.
        root: Name of the scene's root node under /meshcat.
        labels: Draw joint, root-link and marker names.
    """

    def __init__(
        self,
        model: MarkerModel,
        server: MeshcatServer | None = None,
        zmq_url: str | None = None,
        root: str = "artic_est",
        labels: bool = False,
    ) -> None:
        self.model = model
        self._own_server = server is None
        self.server = server if server is not None else MeshcatServer(zmq_url)
        self.vis = self.server.visualizer[root]
        self.root = root
        self.tip = fingertip_marker(model)
        self.radius_m = 0.03 * model.size_m
        self._joint_nodes: list[tuple[int, Any]] = []
        self._marker_nodes = [self.vis[f"markers/{name}"] for name in model.marker_names]
        self._state: list[tuple[bool, bool] | None] = [None] * model.n_markers
        self._pin_viz = None
        self._sent: dict[str, Array] = {}
        self._pipe = self._pipeline_socket()
        self._outstanding = 0
        try:
            self.vis.delete()
            self._draw_body()
            self._draw_markers()
            self._uncertainty = self.vis[f"uncertainty/{model.marker_names[self.tip]}"]
            self._draw_uncertainty()
            if labels:
                self._draw_labels()
            self.look_at(*self._default_camera())
            self.show(model.neutral())
        except BaseException:
            self.close()
            raise

    # construction ---------------------------------------------------------------------------

    def _send(self, node, method: str, *args) -> None:
        """One MeshCat command on `node`. Transforms are pipelined (see `_flush`), the rest synchronous."""
        import zmq

        try:
            if method == "set_transform":
                key = node.path.lower()
                if key in self._sent and np.array_equal(self._sent[key], args[0]):
                    return  # unchanged: a round trip for nothing
                self._sent[key] = np.array(args[0], dtype=float)
                message = _pack_set_transform(key, self._sent[key])
                self._pipe.send_multipart([b"", b"set_transform", key.encode("utf-8"), message])
                self._outstanding += 1
            else:
                self._flush()
                getattr(node, method)(*args)
        except zmq.Again:
            raise ArticError(f"the MeshCat server at {self.server.zmq_url} stopped answering; restart it") from None

    def _flush(self) -> None:
        """Collect the replies of the pipelined transforms (the server handles commands in order)."""
        while self._outstanding:
            self._pipe.recv_multipart()
            self._outstanding -= 1

    def _pipeline_socket(self):
        """A ZeroMQ DEALER on the server: many commands in flight, instead of REQ's one round trip each."""
        import zmq

        socket = zmq.Context.instance().socket(zmq.DEALER)
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.RCVTIMEO, REPLY_TIMEOUT_MS)
        socket.connect(self.server.zmq_url)
        return socket

    def _material(self, color: int, opacity: float = 1.0):
        import meshcat.geometry as mg

        return mg.MeshLambertMaterial(color=color, opacity=opacity)

    def _visual_model(self):
        """The URDF's visual geometry on the model's Pinocchio model, or None when it has none."""
        urdf = str(self.model.config.urdf)
        try:
            visual = pin.buildGeomFromUrdf(
                self.model.pin_model, urdf, pin.GeometryType.VISUAL, package_dirs=[str(self.model.config.urdf.parent)]
            )
        except (RuntimeError, ValueError) as error:
            print(f"warning: {urdf}: cannot load its visual meshes ({str(error).splitlines()[0]}); drawing capsules", file=sys.stderr)
            return None
        return visual if visual.ngeoms else None

    def _draw_body(self) -> None:
        visual = self._visual_model()
        if visual is not None:
            from pinocchio.visualize import MeshcatVisualizer

            viz = MeshcatVisualizer(self.model.pin_model, None, visual)
            viz.viewer = self.server.visualizer  # initViewer would call meshcat features 0.3.2 lacks
            viz.loadViewerModel(rootNodeName=f"{self.root}/body")
            self._pin_viz = viz
            return
        import meshcat.geometry as mg

        pm = self.model.pin_model
        r = self.radius_m
        body, joint_material = self._material(COLORS["body"]), self._material(COLORS["joint"])
        children: dict[int, list[int]] = {j: [] for j in range(pm.njoints)}
        for j in range(1, pm.njoints):
            children[pm.parents[j]].append(j)
        markers_of: dict[int, list[Array]] = {j: [] for j in range(pm.njoints)}
        offsets = self.model.p[self.model.params.offsets].reshape(-1, 3)
        for marker, offset in zip(self.model.config.markers, offsets):
            frame = pm.frames[pm.getFrameId(marker.link, pin.BODY)]
            markers_of[int(frame.parentJoint)].append(frame.placement.act(offset))
        for j in range(pm.njoints):
            node = self.vis[f"body/{pm.names[j]}"]
            self._send(node["joint"], "set_object", mg.Sphere(1.3 * r), joint_material)
            ends = [pm.jointPlacements[c].translation for c in children[j]]
            if not children[j]:
                ends = markers_of[j]
            for k, end in enumerate(ends):
                length = float(np.linalg.norm(end))
                if length < 1e-6:
                    continue
                part = node[f"bone{k}"]
                self._send(part, "set_object", mg.Cylinder(length, r), body)
                transform = _translation(0.5 * end)
                transform[:3, :3] = _y_to(end)
                self._send(part, "set_transform", transform)
                if not children[j]:
                    self._send(node[f"end{k}"], "set_object", mg.Sphere(r), body)
                    self._send(node[f"end{k}"], "set_transform", _translation(end))
            self._joint_nodes.append((j, node))

    def _draw_markers(self) -> None:
        import meshcat.geometry as mg

        r = 0.7 * self.radius_m
        for node in self._marker_nodes:
            self._send(node["estimated/ok"], "set_object", mg.Sphere(r), self._material(COLORS["estimated"]))
            self._send(node["estimated/missing"], "set_object", mg.Sphere(r), self._material(COLORS["missing"]))
            self._send(node["measured/used"], "set_object", mg.Sphere(0.8 * r), self._material(COLORS["measured"]))
            self._send(node["measured/gated"], "set_object", mg.Sphere(0.8 * r), self._material(COLORS["gated"]))
            self._send(node["measured"], "set_transform", _HIDDEN)

    def _draw_uncertainty(self) -> None:
        import meshcat.geometry as mg

        self._send(self._uncertainty, "set_object", mg.Sphere(1.0), self._material(COLORS["uncertainty"], opacity=0.35))
        self._send(self._uncertainty, "set_transform", _HIDDEN)

    def _draw_labels(self) -> None:
        size = 0.3 * self.model.size_m
        positions = self.model.positions(self.model.neutral())
        lift = np.array([0.0, 0.0, 2.5 * self.radius_m])
        for name, p in zip(self.model.marker_names, positions):
            node = self.vis[f"labels/{name}"]
            self._send(node, "set_object", _text_sprite(name, size))
            self._send(node, "set_transform", _translation(p + lift))
        placements = self._joint_placements(self.model.neutral())
        pm = self.model.pin_model
        for j, placement in enumerate(placements):
            name = pm.names[j] if j else self.model.config.base.link
            node = self.vis[f"labels/joint_{pm.names[j]}"]
            self._send(node, "set_object", _text_sprite(name, size))
            self._send(node, "set_transform", _translation(placement[:3, 3] - 1.5 * lift))

    def _default_camera(self) -> tuple[Array, Array]:
        """Target and eye [m]: the markers' centre at the zero pose, seen from 2.5 body sizes away."""
        target = self.model.positions(self.model.neutral()).mean(axis=0)
        direction = np.array([0.5, -1.0, 0.7])
        return target, target + 2.5 * self.model.size_m * direction / np.linalg.norm(direction)

    # drawing --------------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The page showing the scene."""
        return self.server.web_url

    def look_at(self, target: npt.ArrayLike, eye: npt.ArrayLike) -> None:
        """Point the default camera from eye (3,) [m] at target (3,) [m] (world frame).

        MeshCat 0.3.2's camera always looks at the viewer's origin (its orbit controls' target) from
        `position` in the y-up frame /Cameras/default/rotated (x, z, -y of the world). So the world
        as drawn (/meshcat, /Grid, /Axes) is shifted by -target, and the camera sits at eye - target.
        """
        target, eye = np.asarray(target, float), np.asarray(eye, float)
        d = eye - target
        shift = _translation(-target)
        for path in ("/meshcat", "/Grid", "/Axes"):
            self._send(self.server.visualizer[path], "set_transform", shift)
        cameras = self.server.visualizer["/Cameras/default"]
        self._send(cameras, "set_transform", np.eye(4))
        self._send(cameras["rotated/<object>"], "set_property", "position", [float(d[0]), float(d[2]), float(-d[1])])

    def wait_for_browser(self, stop: threading.Event | None = None, poll_s: float = 0.1) -> bool:
        """Block until a browser has the page open (True) or `stop` is set (False)."""
        import zmq

        window = self.server.visualizer.window
        window.zmq_socket.send(b"wait")
        while stop is None or not stop.is_set():
            if window.zmq_socket.poll(int(poll_s * 1000)):
                window.zmq_socket.recv()
                return True
        window.zmq_socket.close(linger=0)  # it still awaits the reply: start a fresh connection
        window.connect_zmq()
        window.zmq_socket.setsockopt(zmq.RCVTIMEO, REPLY_TIMEOUT_MS)
        return False

    def _joint_placements(self, q: Array) -> list[Array]:
        """world_T_joint (4, 4) of every Pinocchio joint at q (after `model.kinematics`)."""
        base = self.model.base_pose().homogeneous
        return [base @ self.model.data.oMi[j].homogeneous for j in range(self.model.pin_model.njoints)]

    def show(
        self,
        q: npt.ArrayLike,
        measured: npt.ArrayLike | None = None,
        gated: npt.ArrayLike | None = None,
        cov_qq: npt.ArrayLike | None = None,
    ) -> None:
        """Draw the body at q (nq,) with its markers.

        Args:
            q: Configuration (nq,).
            measured: Marker frame (M, 3) [m], NaN = missing; None hides the measured markers.
            gated: Markers (M,) the filter's gate rejected; None for none.
            cov_qq: Covariance of q (nv, nv) in the tangent space; None hides the uncertainty.
        """
        q = np.asarray(q, dtype=float)
        positions, jac = self.model.kinematics(q)
        positions, tip_jac = positions.copy(), jac[self.tip].copy()
        if self._pin_viz is not None:
            self._send(self.vis["body"], "set_transform", self.model.base_pose().homogeneous)
            self._flush()
            self._pin_viz.display(q)
        else:
            for transform, (_, node) in zip(self._joint_placements(q), self._joint_nodes):
                self._send(node, "set_transform", transform)
        frame = None if measured is None else np.asarray(measured, dtype=float).reshape(-1, 3)
        rejected = np.zeros(self.model.n_markers, bool) if gated is None else np.asarray(gated, bool)
        for i, node in enumerate(self._marker_nodes):
            missing = frame is not None and bool(np.isnan(frame[i]).any())
            state = (missing, bool(rejected[i]))
            if state != self._state[i]:
                self._send(node["estimated/ok"], "set_transform", _HIDDEN if missing else _SHOWN)
                self._send(node["estimated/missing"], "set_transform", _SHOWN if missing else _HIDDEN)
                self._send(node["measured/used"], "set_transform", _HIDDEN if state[1] else _SHOWN)
                self._send(node["measured/gated"], "set_transform", _SHOWN if state[1] else _HIDDEN)
                self._state[i] = state
            self._send(node["estimated"], "set_transform", _translation(positions[i]))
            self._send(node["measured"], "set_transform", _HIDDEN if frame is None or missing else _translation(frame[i]))
        if cov_qq is None:
            self._send(self._uncertainty, "set_transform", _HIDDEN)
        else:
            cov = position_covariance(tip_jac, np.asarray(cov_qq, dtype=float))
            self._send(self._uncertainty, "set_transform", ellipsoid_transform(positions[self.tip], cov))
        self._flush()

    def close(self) -> None:
        """End the server if this scene started it."""
        import zmq

        with contextlib.suppress(zmq.ZMQError, ArticError):
            if self.server.running:
                self._flush()
        self._pipe.close(linger=0)
        if self._own_server:
            self.server.close()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# preview and replay ---------------------------------------------------------------------------


def frame_names(model: MarkerModel) -> dict[str, list[str]]:
    """The names a preview shows: root link, joints (tracked), links, markers."""
    return {
        "root link": [model.config.base.link],
        "joints": list(model.joint_names),
        "links": list(model.config.urdf_info.links),
        "markers": list(model.marker_names),
    }


def sweep_configurations(model: MarkerModel, seconds_per_joint: float = 2.0, rate_hz: float = DISPLAY_HZ) -> Iterator[tuple[str, Array]]:
    """(joint, q) poses moving each tracked joint in turn 0 -> upper -> lower -> 0 (clipped to its limits).

    A joint without limits sweeps ±1 rad (±5 cm for a prismatic joint); the others stay at zero.
    """
    pm = model.pin_model
    n = max(2, int(round(seconds_per_joint * rate_hz)))
    for name in model.joint_names:
        joint = pm.joints[pm.getJointId(name)]
        i = joint.idx_q
        unit = "m" if model.config.urdf_info.joints[name].type == "prismatic" else "rad"
        lo, hi = (-UNBOUNDED_SWEEP[unit], UNBOUNDED_SWEEP[unit])
        if joint.nq == 1:
            if np.isfinite(model.lower[i]):
                lo = model.lower[i]
            elif np.isfinite(model.upper[i]):
                lo = model.upper[i] - 2 * UNBOUNDED_SWEEP[unit]
            hi = model.upper[i] if np.isfinite(model.upper[i]) else lo + 2 * UNBOUNDED_SWEEP[unit]
        start = float(np.clip(0.0, lo, hi))
        waypoints = np.array([start, hi, lo, start])
        distance = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(waypoints)))])
        for s in np.union1d(np.linspace(0.0, distance[-1], n), distance):  # through the limits exactly
            value = float(np.interp(s, distance, waypoints))
            q = model.neutral()
            if joint.nq == 2:
                q[i], q[i + 1] = np.cos(value), np.sin(value)
            else:
                q[i] = value
            yield name, q


class _Pacer:
    """Sleeps so that successive `wait()` calls are at least 1/rate_hz apart."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.next = wallclock.perf_counter()

    def wait(self, stop: threading.Event | None = None) -> None:
        self.next += self.period
        delay = self.next - wallclock.perf_counter()
        if delay > 0:
            if stop is not None:
                stop.wait(delay)
            else:
                wallclock.sleep(delay)
        else:
            self.next = wallclock.perf_counter()  # behind: drop the backlog, never catch up


def preview(scene: Scene, seconds_per_joint: float = 2.0, hold_s: float = 0.0, stop: threading.Event | None = None) -> int:
    """Sweep each joint through its limits at <= 60 Hz, back to zero, then hold; returns frames drawn."""
    pacer = _Pacer(DISPLAY_HZ)
    drawn = 0
    for _, q in sweep_configurations(scene.model, seconds_per_joint):
        if stop is not None and stop.is_set():
            break
        scene.show(q)
        drawn += 1
        pacer.wait(stop)
    scene.show(scene.model.neutral())
    if hold_s > 0:
        (stop or threading.Event()).wait(hold_s)
    return drawn + 1


def replay(scene: Scene, track, data=None, speed: float = 1.0, rate_hz: float = DISPLAY_HZ, stop: threading.Event | None = None) -> int:
    """Play a finished Track at real speed (× speed) at <= rate_hz; returns the frames drawn.

    Args:
        scene: Where to draw.
        track: A `tracking.Track`; its q_std gives the (diagonal) uncertainty.
        data: The MarkerData it came from, to show the measured markers (nearest frame in time).
        speed: Playback speed factor.
        rate_hz: Display rate [Hz].
        stop: Ends the replay early when set.
    """
    if not speed > 0:
        raise ArticError(f"replay speed {speed} is not > 0; give a factor like 1 (real time)")
    start = wallclock.perf_counter()
    pacer = _Pacer(rate_hz)
    drawn = 0
    last = len(track) - 1
    while stop is None or not stop.is_set():
        t = track.time[0] + speed * (wallclock.perf_counter() - start)
        k = min(int(np.searchsorted(track.time, t, side="right")) - 1, last)
        frame = None
        if data is not None:
            f = min(int(np.searchsorted(data.times, track.time[k] - 1e-9)), len(data) - 1)
            frame = data.markers[f]
        scene.show(track.q[k], frame, track.gated[k], np.diag(track.q_std[k] ** 2))
        drawn += 1
        if k == last:
            break
        pacer.wait(stop)
    return drawn


# live display in its own process --------------------------------------------------------------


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
            raise ArticError(f"--viz: {message}")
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
            cov_qq: The filter's q covariance (nv, nv) (e.g. `ekf.cov[:nv, :nv]`); None uses diag(q_std²).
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


__all__: Sequence[str] = [
    "COLORS",
    "LiveView",
    "MeshcatServer",
    "Scene",
    "ellipsoid_transform",
    "fingertip_marker",
    "frame_names",
    "position_covariance",
    "preview",
    "probe_server",
    "replay",
    "sweep_configurations",
]
