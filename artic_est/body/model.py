"""MarkerModel: a URDF with markers and calibratable parameters, on a Pinocchio model.

Configuration `q` (nq,) is Pinocchio's: for a floating base q[0:3] is the root position [m] and
q[3:7] its orientation quaternion (x, y, z, w), then the tracked joints [rad] or [m] (a continuous
joint takes two entries, cos and sin). Velocities and Jacobian columns live in the tangent space
(nv,): for a floating base v[0:6] is the root's twist in its LOCAL frame (linear [m], angular
[rad]), then one coordinate per tracked joint.

Parameter vector `p` (P,): the fixed base pose, segment lengths, marker offsets (`parameters.py`).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..config import ModelConfig, config_from_urdf, load_config
from ..errors import ConfigError
from ..kernels import marker_kinematics, placement_view
from .joints import JointTable
from .layout import marker_layout
from .parameters import build_parameters, parameter_covariance
from .plugins import plugin_config_path

Array = npt.NDArray[np.float64]


class MarkerModel:
    """A URDF body with markers, its Pinocchio model and data, and the parameters calibration fits.

    The fast path `kinematics(q)` runs one Pinocchio pass (computeJointJacobians) and one compiled
    kernel reading the joint placements and data.J in place: positions (M, 3) [m] and
    d positions / d v (M, 3, nv), LOCAL_WORLD_ALIGNED, for the current parameters.
    """

    def __init__(self, config: ModelConfig, values: npt.ArrayLike | None = None) -> None:
        self.config = config
        info = config.urdf_info
        self.floating = config.base.mode == "floating"
        try:
            if self.floating:
                full = pin.buildModelFromUrdf(str(config.urdf), pin.JointModelFreeFlyer(), "base")
            else:
                full = pin.buildModelFromUrdf(str(config.urdf))
        except (RuntimeError, ValueError) as exc:
            raise ConfigError(f"{config.urdf}: Pinocchio cannot parse the URDF ({str(exc).splitlines()[0]}); fix the file") from None
        locked = [full.getJointId(j) for j in info.movable_joints if j not in config.joints]
        model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        self.pin_model: pin.Model = model
        self.marker_names = tuple(m.name for m in config.markers)
        self.joint_names = config.joints
        self.n_markers = len(self.marker_names)
        self.nq, self.nv = model.nq, model.nv

        self.layout = marker_layout(model, config)

        self.params = build_parameters(config)
        self.param_covariance = parameter_covariance(config, self.params)
        self.marker_std = np.array(config.marker_std)
        self.predict_hz = config.predict_hz
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        self.lower[~np.isfinite(self.lower)] = -np.inf
        self.upper[~np.isfinite(self.upper)] = np.inf
        if self.floating:
            self.lower[:7], self.upper[:7] = -np.inf, np.inf
        self.jerk_psd = self._tangent_psd()
        self._prior_rot = pin.rpy.rpyToMatrix(np.array(config.base.prior.rpy))  # a fixed base's orientation at r = 0

        self.data = model.createData()
        self._placements, self._placement_refs = placement_view(self.data)  # the view, the SE3 references it keeps alive
        self._placements_copied = self._placement_refs is None
        self._jacobian = self.data.J.reshape(6, self.nv)  # (6,) when nv == 1; a view either way
        self._positions = np.empty((self.n_markers, 3))
        self._jac = np.empty((self.n_markers, 3, self.nv))
        self.p = self.params.values.copy()
        self.set_params(self.params.values if values is None else values)

    def __reduce__(self):
        """Copies and pickles rebuild the model: the fast path views Pinocchio's memory in place."""
        return (self.__class__, (self.config, self.p.copy()))

    # construction ---------------------------------------------------------------------------

    @classmethod
    def from_yaml(cls, path: str | Path) -> MarkerModel:
        """Model from a config YAML (a calibrated YAML is one too)."""
        return cls(load_config(path))

    @classmethod
    def from_urdf(cls, path: str | Path) -> MarkerModel:
        """Model from a bare URDF: its `marker_<name>` links are the markers."""
        return cls(config_from_urdf(path))

    @classmethod
    def from_plugin(cls, name: str) -> MarkerModel:
        """Model of a reference plugin (`plugins/<name>/model.yaml`)."""
        return cls.from_yaml(plugin_config_path(name))

    def _tangent_psd(self) -> Array:
        """Jerk spectral density per tangent coordinate, shape (nv,)."""
        psd = np.empty(self.nv)
        if self.floating:
            psd[:3] = self.config.jerk_psd["base_xyz"]
            psd[3:6] = self.config.jerk_psd["base_rot"]
        table = self.joint_table
        for n, name in enumerate(table.names):
            psd[table.v_index[n] : table.v_index[n] + table.nv[n]] = self.config.jerk_psd[name]
        return psd

    # parameters -----------------------------------------------------------------------------

    def set_params(self, p: npt.ArrayLike) -> None:
        """Make `p` (P,) the current parameters: joint placements, marker positions, base pose."""
        p = np.asarray(p, dtype=float)
        if p.shape != (len(self.params),):
            raise ValueError(f"p has shape {p.shape}, expected ({len(self.params)},)")
        self.p = p.copy()
        prm = self.params
        if self.floating:
            self._rot_base, self._trans_base = np.eye(3), np.zeros(3)
        else:
            self._base_r = p[3:6].copy()
            self._rot_base = self._prior_rot @ pin.exp3(self._base_r)
            self._trans_base = p[0:3].copy()
        lengths = p[prm.segments]
        layout = self.layout
        along = lengths[:, None] * layout.segment_axis  # (S, 3) in the parent links' frames
        translations = layout.segment_parent_trans + np.einsum("kij,kj->ki", layout.segment_parent_rot, along)
        placements = self.pin_model.jointPlacements  # references into the model: set in place
        for j, translation in zip(layout.segment_joint, translations):
            placements[int(j)].translation = translation
        offsets = p[prm.offsets].reshape(self.n_markers, 3)
        self._marker_local = np.einsum("mij,mj->mi", layout.link_rot, offsets) + layout.link_trans

    def base_pose(self) -> pin.SE3:
        """world_T_root for a fixed base (identity for a floating base, whose pose is in q)."""
        return pin.SE3(self._rot_base, self._trans_base)

    # kinematics -----------------------------------------------------------------------------

    def kinematics(self, q: npt.ArrayLike) -> tuple[Array, Array]:
        """Marker positions (M, 3) [m] and d positions / d v (M, 3, nv) at q, current parameters.

        The arrays are reused buffers: copy them to keep them past the next call.
        """
        pin.computeJointJacobians(self.pin_model, self.data, np.asarray(q, dtype=float))
        if self._placements_copied:
            self._placements[:] = [np.concatenate([m.rotation.reshape(-1, order="F"), m.translation]) for m in self.data.oMi]
        marker_kinematics(
            self._placements,
            self._jacobian,
            self.layout.marker_joint,
            self._marker_local,
            self.layout.support,
            self._rot_base,
            self._trans_base,
            self._positions,
            self._jac,
        )
        return self._positions, self._jac

    def positions(self, q: npt.ArrayLike) -> Array:
        """Marker world positions (M, 3) [m] at q with the current parameters (a fresh array)."""
        return self.kinematics(q)[0].copy()

    def h(self, p: npt.ArrayLike, q: npt.ArrayLike) -> Array:
        """Measurement model: marker world positions (M, 3) [m] for parameters p and configuration q (the model's p unchanged)."""
        with self.parameters_at(p):
            return self.positions(q)

    def dh_dq(self, p: npt.ArrayLike, q: npt.ArrayLike) -> Array:
        """d h / d v of shape (M, 3, nv): tangent space, LOCAL_WORLD_ALIGNED (the model's p unchanged)."""
        with self.parameters_at(p):
            return self.kinematics(q)[1].copy()

    def dh_dp(self, p: npt.ArrayLike, q: npt.ArrayLike) -> Array:
        """d h / d p of shape (M, 3, P) [m per unit of each parameter] (the model's p unchanged)."""
        with self.parameters_at(p):
            positions, _ = self.kinematics(q)
            return self.param_jacobian(positions)

    @contextlib.contextmanager
    def parameters_at(self, p: npt.ArrayLike) -> Iterator[None]:
        """Inside the block the model computes with parameters p (P,); after it, its own p again."""
        p = np.asarray(p, dtype=float)
        if p.shape == self.p.shape and np.array_equal(p, self.p):
            yield
            return
        kept = self.p
        self.set_params(p)
        try:
            yield
        finally:
            self.set_params(kept)

    def param_jacobian(self, positions: Array) -> Array:
        """d h / d p (M, 3, P) at the configuration of the last `kinematics` call, whose positions are given."""
        return self._param_jacobians(positions[None], self._placements[None])[0]

    def batch_kinematics(self, qs: npt.ArrayLike) -> tuple[Array, Array, Array]:
        """Kinematics of N configurations qs (N, nq) at the current parameters, fresh arrays.

        Returns:
            positions (N, M, 3) [m], d positions / d v (N, M, 3, nv) (LOCAL_WORLD_ALIGNED) and
            d positions / d p (N, M, 3, P) (`param_jacobian` of each).
        """
        qs = np.asarray(qs, dtype=float)
        n = len(qs)
        positions = np.empty((n, self.n_markers, 3))
        jq = np.empty((n, self.n_markers, 3, self.nv))
        placements = np.empty((n,) + self._placements.shape)
        for i, q in enumerate(qs):
            positions[i], jq[i] = self.kinematics(q)
            placements[i] = self._placements
        return positions, jq, self._param_jacobians(positions, placements)

    def _param_jacobians(self, positions: Array, placements: Array) -> Array:
        """d h / d p (N, M, 3, P) of N configurations from their marker positions (N, M, 3) [m] and
        joint placements (N, n_joints, 12) (data.oMi as `kernels.placement_view` lays it out).

        A segment length moves every marker its joint supports along the segment axis in the
        world; an offset moves its marker by the rotation of the marker's link; a fixed base's
        position moves everything, its rotation vector r turns everything about the root:
        d(R_prior exp(r) x)/dr = -R [x]x Jexp3(r).
        """
        n = len(positions)
        prm = self.params
        out = np.zeros((n, self.n_markers, 3, len(prm)))
        rot_base = self._rot_base
        joint_rot = placements[:, :, :9].reshape(n, -1, 3, 3).transpose(0, 1, 3, 2)  # column-major -> (N, n_joints, 3, 3)
        if not self.floating:
            out[..., 0:3] = np.eye(3)
            root = (positions - self._trans_base) @ rot_base  # root-frame positions (N, M, 3)
            turned = np.cross(root[..., None, :], pin.Jexp3(self._base_r).T)  # (N, M, 3 columns, 3): root x Jexp3's columns
            out[..., 3:6] = -(turned @ rot_base.T).swapaxes(-1, -2)
        layout = self.layout
        for k, (parent, axis) in enumerate(zip(layout.segment_parent, layout.segment_axis_in_parent)):
            direction = rot_base @ joint_rot[:, parent] @ axis  # (N, 3)
            column = out[..., prm.segments.start + k]  # a view (N, M, 3)
            column[:, layout.segment_moves[k]] = direction[:, None, :]
        marker_rot = rot_base @ joint_rot[:, layout.marker_joint] @ layout.link_rot  # (N, M, 3, 3)
        for i in range(self.n_markers):
            start = prm.offsets.start + 3 * i
            out[:, i, :, start : start + 3] = marker_rot[:, i]
        return out

    # configuration arithmetic ---------------------------------------------------------------

    def neutral(self) -> Array:
        """The zero pose q (nq,): the URDF's zero pose, the base at its prior for a floating base."""
        q = pin.neutral(self.pin_model)
        if self.floating:
            prior = self.config.base.prior
            q[:3] = prior.xyz
            q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(np.array(prior.rpy))).coeffs()
        return q

    def integrate(self, q: npt.ArrayLike, v: npt.ArrayLike) -> Array:
        """q ⊕ v on the configuration manifold (pin.integrate)."""
        return pin.integrate(self.pin_model, np.asarray(q, float), np.asarray(v, float))

    def difference(self, q0: npt.ArrayLike, q1: npt.ArrayLike) -> Array:
        """q1 ⊖ q0 in the tangent space (pin.difference), shape (nv,)."""
        return pin.difference(self.pin_model, np.asarray(q0, float), np.asarray(q1, float))

    def clip(self, q: Array) -> Array:
        """q with every bounded coordinate inside the joint limits (in place, returned)."""
        np.clip(q, self.lower, self.upper, out=q)
        return q

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> Array:
        """A uniform random q inside the limits (shrunk by `margin` of each range); base at its prior."""
        q = self.neutral()
        table = self.joint_table
        for n, i in enumerate(table.q_index):
            if table.continuous[n]:  # cos, sin
                angle = rng.uniform(-np.pi, np.pi)
                q[i : i + 2] = np.cos(angle), np.sin(angle)
            else:
                lo, hi, span = table.lower[n], table.upper[n], table.span[n]
                q[i] = rng.uniform(lo + margin * span, hi - margin * span)
        return q

    def joint_values(self, q: npt.ArrayLike) -> Array:
        """One value per tracked joint (angle [rad] or position [m]), shape (n_joints,)."""
        return self.joint_table.values(q)

    @functools.cached_property
    def joint_table(self) -> JointTable:
        """The tracked joints' indices, widths, kinds, units, limits and display units, built once (`joints.JointTable`)."""
        pm, info = self.pin_model, self.config.urdf_info
        joints = [pm.joints[pm.getJointId(name)] for name in self.joint_names]
        return JointTable.build(
            names=self.joint_names,
            kinds=[info.joints[name].type for name in self.joint_names],
            q_index=[j.idx_q for j in joints],
            v_index=[j.idx_v for j in joints],
            nq=[j.nq for j in joints],
            nv=[j.nv for j in joints],
            q_lower=self.lower,
            q_upper=self.upper,
        )

    @functools.cached_property
    def tangent_names(self) -> tuple[str, ...]:
        """Name of each tangent coordinate (nv,): base_x..base_rz for a floating base, then each joint at its
        `joint_tangent_index` (Pinocchio's order, which need not be the config's `joints:` order)."""
        names = ["base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz"][: 6 if self.floating else 0]
        names += [""] * (self.nv - len(names))
        table = self.joint_table
        for name, v in zip(table.names, table.v_index):
            names[v] = name
        return tuple(names)

    def joint_tangent_index(self, name: str) -> int:
        """Index in the tangent space (nv,) of a tracked joint."""
        table = self.joint_table
        if name in table.names:
            return int(table.v_index[table.names.index(name)])
        return self.pin_model.joints[self.pin_model.getJointId(name)].idx_v  # a floating base ('base'): 0; else IndexError

    def with_params(self, values: npt.ArrayLike, covariance: npt.ArrayLike | None = None, **config_changes) -> MarkerModel:
        """A new model whose initial parameters are `values` (same config otherwise).

        Args:
            covariance: The parameters' posterior covariance (P, P) in `params.names` order
                (`param_covariance`); default the model's own.
        """
        if covariance is not None:
            config_changes["covariance"] = (self.params.names, np.array(covariance, dtype=float))
        return MarkerModel(replace(self.config, **config_changes) if config_changes else self.config, values)

    @property
    def moved_by(self) -> npt.NDArray[np.bool_]:
        """(M, nv): True where tangent coordinate k moves marker i (a floating base's six move them all)."""
        return np.asarray(self.layout.support > 0)

    @property
    def root_markers(self) -> npt.NDArray[np.bool_]:
        """Markers (M,) on the root body: moved by no joint (only by a floating base's pose)."""
        first = 6 if self.floating else 0
        return np.asarray(~self.moved_by[:, first:].any(axis=1))

    @functools.cached_property
    def branches(self) -> list[tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]]:
        """The body's branches below the root: (their markers, the q indices of the joints that move them), one per
        group of markers sharing their first moving joint (a finger: its markers and its joints)."""
        first = 6 if self.floating else 0
        moved = self.moved_by[:, first:]  # (M, nv - first)
        table = self.joint_table
        joints = [(int(i), int(n), int(k)) for i, n, k in zip(table.q_index, table.nq, table.v_index)]  # (idx_q, nq, idx_v)
        groups: dict[int, list[int]] = {}
        for i in range(self.n_markers):
            if moved[i].any():
                groups.setdefault(int(np.flatnonzero(moved[i])[0]), []).append(i)
        branches = []
        for markers in groups.values():
            columns = set(np.flatnonzero(moved[markers].any(axis=0)) + first)
            q_index = [k for i, n, v in joints if v in columns for k in range(i, i + n)]
            branches.append((np.array(markers, dtype=np.int64), np.array(q_index, dtype=np.int64)))
        return branches

    @property
    def size_m(self) -> float:
        """A typical size of the body [m]: the largest marker spread at the zero pose."""
        positions = self.positions(self.neutral())
        return float(np.max(np.linalg.norm(positions[:, None] - positions[None], axis=-1))) or 0.1

