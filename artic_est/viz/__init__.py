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

Modules, each importing only from those before it: `geometry` (transforms, the fingertip, its ellipsoid),
`wire` (the msgpack set_transform fast path), `server` (`MeshcatServer`), `scene` (`Scene`), `playback`
(`preview`, `replay`), `live` (`LiveView`). The public names load on first use (PEP 562).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .geometry import SIGMA_SCALE, ellipsoid_transform, fingertip_marker, position_covariance
    from .live import LiveView
    from .playback import DISPLAY_HZ, frame_names, preview, replay, sweep_configurations
    from .scene import COLORS, Scene
    from .server import MeshcatServer, probe_server

_LAZY = {  # public name -> the submodule that defines it
    "SIGMA_SCALE": "geometry",
    "ellipsoid_transform": "geometry",
    "fingertip_marker": "geometry",
    "position_covariance": "geometry",
    "MeshcatServer": "server",
    "probe_server": "server",
    "COLORS": "scene",
    "Scene": "scene",
    "DISPLAY_HZ": "playback",
    "frame_names": "playback",
    "preview": "playback",
    "replay": "playback",
    "sweep_configurations": "playback",
    "LiveView": "live",
}

__all__ = [
    "COLORS",
    "DISPLAY_HZ",
    "LiveView",
    "MeshcatServer",
    "SIGMA_SCALE",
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

__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
