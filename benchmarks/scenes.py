"""Scenes shared by the benchmarks: the index finger, a 26-DOF hand, a DOF sweep of chains.

* `index_finger()`: the reference plugin (4 DOF, 7 markers).
* `hand()`: `plugins/hand` when it exists, else `generated_hand()`: a synthetic hand, a floating palm
  (6 DOF) and five fingers of four joints each (abduction z, MCP/PIP/DIP flexion y) = 26 DOF, with
  5 palm markers and 5 per finger (2 proximal, 2 intermediate, 1 distal) = 30 markers.
  `hand_scenes()` gives both when the plugin exists (its marker set may differ from 30).
* `chain(n_dof)`: a fixed-base serial chain of `n_dof` revolute joints (axes alternating y, z,
  3 cm links) with 2 base markers, one per link and one more on the tip (n_dof + 3 markers).

Generated URDF and YAML files go to one temporary folder per process, removed at exit. Every
scene is a fresh `MarkerModel`. Lengths in [m], angles in [rad].
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

from artic_est.body.model import MarkerModel
from artic_est.body.plugins import plugin_config_path, plugin_names

DOF_SWEEP = (4, 8, 12, 16, 20, 26)
"""Chain sizes of the DOF sweep."""

HAND_FINGERS = (
    # name, base position on the palm [m], rpy of the finger base [rad], phalanx lengths [m]
    ("thumb", (0.020, 0.030, -0.010), (-0.9, 0.0, 0.8), (0.040, 0.032, 0.025)),
    ("index", (0.080, 0.025, 0.0), (0.0, 0.0, 0.05), (0.045, 0.025, 0.020)),
    ("middle", (0.085, 0.005, 0.0), (0.0, 0.0, 0.0), (0.050, 0.030, 0.022)),
    ("ring", (0.080, -0.015, 0.0), (0.0, 0.0, -0.05), (0.047, 0.028, 0.021)),
    ("little", (0.072, -0.033, 0.0), (0.0, 0.0, -0.1), (0.038, 0.022, 0.018)),
)
PALM_MARKERS = ((0.010, 0.025, 0.012), (0.010, -0.025, 0.012), (0.050, 0.030, 0.012), (0.050, -0.030, 0.012), (0.040, 0.0, 0.014))
JERK_PSD = 2.0e4  # rad^2/s^5, the index finger plugin's value


@lru_cache(maxsize=1)
def _folder() -> Path:
    path = Path(tempfile.mkdtemp(prefix="artic_est_bench_"))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


def _marker(name: str, parent: str, xyz) -> str:
    x, y, z = xyz
    return (
        f'  <link name="marker_{name}"/>\n'
        f'  <joint name="marker_{name}_joint" type="fixed"><parent link="{parent}"/><child link="marker_{name}"/>'
        f'<origin xyz="{x} {y} {z}"/></joint>\n'
    )


def _revolute(name: str, parent: str, child: str, xyz, axis: str, lower: float, upper: float, rpy=(0.0, 0.0, 0.0)) -> str:
    x, y, z = xyz
    return (
        f'  <joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{x} {y} {z}" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/><axis xyz="{axis}"/>'
        f'<limit lower="{lower}" upper="{upper}" effort="1" velocity="20"/></joint>\n'
    )


def hand_urdf() -> str:
    """The synthetic hand as URDF text (see the module docstring)."""
    parts = ['<?xml version="1.0"?>\n<robot name="bench_hand">\n  <link name="palm"/>\n']
    for i, xyz in enumerate(PALM_MARKERS):
        parts.append(_marker(f"palm{i}", "palm", xyz))
    for name, origin, rpy, (l1, l2, l3) in HAND_FINGERS:
        links = [f"{name}_{s}" for s in ("saddle", "proximal", "intermediate", "distal")]
        parts += [f'  <link name="{link}"/>\n' for link in links]
        parts.append(_revolute(f"{name}_abd", "palm", links[0], origin, "0 0 1", -0.35, 0.35, rpy))
        parts.append(_revolute(f"{name}_mcp", links[0], links[1], (0, 0, 0), "0 1 0", -0.35, 1.57))
        parts.append(_revolute(f"{name}_pip", links[1], links[2], (l1, 0, 0), "0 1 0", -0.10, 1.75))
        parts.append(_revolute(f"{name}_dip", links[2], links[3], (l2, 0, 0), "0 1 0", -0.20, 1.40))
        parts.append(_marker(f"{name}1", links[1], (0.3 * l1, 0.003, 0.009)))
        parts.append(_marker(f"{name}2", links[1], (0.7 * l1, -0.003, 0.008)))
        parts.append(_marker(f"{name}3", links[2], (0.3 * l2, -0.003, 0.007)))
        parts.append(_marker(f"{name}4", links[2], (0.7 * l2, 0.003, 0.007)))
        parts.append(_marker(f"{name}5", links[3], (0.7 * l3, 0.0, 0.006)))
    parts.append("</robot>\n")
    return "".join(parts)


def chain_urdf(n_dof: int) -> str:
    """A serial chain of n_dof revolute joints (axes y, z, y, ...; 3 cm links) with n_dof + 3 markers."""
    link_m = 0.03
    parts = [f'<?xml version="1.0"?>\n<robot name="chain{n_dof}">\n  <link name="link0"/>\n']
    parts.append(_marker("b0", "link0", (-0.02, 0.01, 0.01)))
    parts.append(_marker("b1", "link0", (-0.01, -0.01, 0.01)))
    for k in range(1, n_dof + 1):
        parts.append(f'  <link name="link{k}"/>\n')
        origin = (0.0 if k == 1 else link_m, 0.0, 0.0)
        parts.append(_revolute(f"j{k}", f"link{k - 1}", f"link{k}", origin, "0 1 0" if k % 2 else "0 0 1", -0.8, 0.8))
        parts.append(_marker(f"m{k}", f"link{k}", (0.5 * link_m, 0.004 * (-1) ** k, 0.008)))
    parts.append(_marker("tip", f"link{n_dof}", (link_m, 0.0, 0.006)))
    parts.append("</robot>\n")
    return "".join(parts)


def index_finger() -> MarkerModel:
    """The reference plugin `plugins/index_finger` (4 DOF, 7 markers)."""
    return MarkerModel.from_plugin("index_finger")


def hand() -> MarkerModel:
    """`plugins/hand` if installed, else the synthetic 26-DOF, 30-marker floating hand."""
    if "hand" in plugin_names():
        return MarkerModel.from_yaml(plugin_config_path("hand"))
    return generated_hand()


def generated_hand() -> MarkerModel:
    """The synthetic 26-DOF, 30-marker floating hand (see `hand_urdf`)."""
    folder = _folder()
    (folder / "hand.urdf").write_text(hand_urdf())
    (folder / "hand.yaml").write_text(
        "name: bench_hand\nurdf: hand.urdf\n"
        "base: {link: palm, mode: floating, prior: {xyz: [0, 0, 0], rpy: [0, 0, 0]}}\n"
        f"noise: {{marker_std: 0.003, jerk_psd: {{base_xyz: 10.0, base_rot: {JERK_PSD}}}}}\n"
    )
    return MarkerModel.from_yaml(folder / "hand.yaml")


def hand_scenes() -> list[tuple[str, MarkerModel]]:
    """(name, model) of the 26-DOF hands to benchmark: `plugins/hand` if installed, and the generated one."""
    out = [("hand_plugin", hand())] if "hand" in plugin_names() else []
    return out + [("hand_gen", generated_hand())]


def chain(n_dof: int) -> MarkerModel:
    """A fixed-base chain of n_dof revolute joints (see `chain_urdf`), every joint tracked."""
    path = _folder() / f"chain{n_dof}.urdf"
    path.write_text(chain_urdf(n_dof))
    return MarkerModel.from_urdf(path)
