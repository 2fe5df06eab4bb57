"""The `Scene`: a MarkerModel drawn in MeshCat (body, measured and estimated markers, uncertainty, labels).

Hidden nodes are scaled to ~0 by their transform rather than toggled with `set_property("visible")`,
because the server keeps every property command ever sent. Nothing here calls `get_image`, which
blocks without a browser in meshcat-python 0.3.2.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..body.model import MarkerModel
from ..errors import ArticError
from .geometry import _translation, _y_to, ellipsoid_transform, fingertip_marker, position_covariance
from .server import REPLY_TIMEOUT_MS, MeshcatServer
from .wire import _pack_set_transform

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

_HIDDEN = np.diag([1e-9, 1e-9, 1e-9, 1.0])
_SHOWN = np.eye(4)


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
