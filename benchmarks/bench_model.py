"""Marker kinematics speed: one `MarkerModel.kinematics(q)` (h + dh/dq) against plain Pinocchio.

Cases per scene (index finger; 26-DOF hand; optionally the DOF sweep):
  ours        model.kinematics(q): computeJointJacobians + one compiled kernel
  pin_get     computeJointJacobians + updateFramePlacements + getFrameJacobian per marker
  pin_compute forwardKinematics + updateFramePlacements + computeFrameJacobian per marker
Both baselines run on a copy of the Pinocchio model with one OP_FRAME per marker (LOCAL_WORLD_ALIGNED,
rows 0-2) and fill the same (M, 3) and (M, 3, nv) arrays; they are checked against ours first.
Also the two halves of ours (pin.computeJointJacobians alone, the kernel alone).
Goal: ours <= 15 µs on the index finger.
"""

from __future__ import annotations

import argparse

import numpy as np
import pinocchio as pin

from artic_est.kernels import marker_kinematics

import scenes
from timing import Stats, command_line, compare, measure, save, table

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class PinBaseline:
    """Marker positions and Jacobians with one Pinocchio frame call per marker."""

    def __init__(self, model) -> None:
        self.model = model
        pm = pin.Model(model.pin_model)
        self.frames = []
        for marker in model.config.markers:
            link = pm.getFrameId(marker.link, pin.BODY)
            parent = pm.frames[link]
            placement = parent.placement * pin.SE3(np.eye(3), np.array(marker.offset))
            self.frames.append(pm.addFrame(pin.Frame(f"bench_{marker.name}", parent.parentJoint, link, placement, pin.FrameType.OP_FRAME)))
        self.pm, self.data = pm, pm.createData()
        self.positions = np.empty((model.n_markers, 3))
        self.jac = np.empty((model.n_markers, 3, model.nv))

    def get(self, q: np.ndarray):
        pm, data = self.pm, self.data
        pin.computeJointJacobians(pm, data, q)
        pin.updateFramePlacements(pm, data)
        for i, fid in enumerate(self.frames):
            self.positions[i] = data.oMf[fid].translation
            self.jac[i] = pin.getFrameJacobian(pm, data, fid, LWA)[:3]
        return self.positions, self.jac

    def compute(self, q: np.ndarray):
        pm, data = self.pm, self.data
        pin.forwardKinematics(pm, data, q)
        pin.updateFramePlacements(pm, data)
        for i, fid in enumerate(self.frames):
            self.positions[i] = data.oMf[fid].translation
            self.jac[i] = pin.computeFrameJacobian(pm, data, q, fid, LWA)[:3]
        return self.positions, self.jac

    def check(self, qs) -> float:
        """Largest difference [m] to ours over the configurations (positions and Jacobians, in the root frame)."""
        worst = 0.0
        base = self.model.base_pose()
        for q in qs:
            pos, jac = self.model.kinematics(q)
            for fn in (self.get, self.compute):
                bp, bj = fn(q)
                worst = max(
                    worst,
                    np.abs(bp @ base.rotation.T + base.translation - pos).max(),
                    np.abs(np.einsum("ij,mjk->mik", base.rotation, bj) - jac).max(),
                )
        return float(worst)


def bench_scene(name: str, model, args) -> dict[str, Stats]:
    rng = np.random.default_rng(0)
    qs = [model.random_configuration(rng, 0.05) for _ in range(64)]
    baseline = PinBaseline(model)
    error = baseline.check(qs[:8])
    if error > 1e-9:
        raise RuntimeError(f"{name}: the Pinocchio baseline differs from model.kinematics by {error:.2e}")
    it = iter(range(10**12))

    def cycle(fn):
        return lambda: fn(qs[next(it) % 64])

    m = model
    kernel_args = (
        m._placements, m._jacobian, m.layout.marker_joint, m._marker_local, m.layout.support, m._rot_base, m._trans_base,
        m._positions, m._jac,
    )
    kw = dict(calls=args.calls, runs=args.runs, warmup=args.warmup)
    out = {
        f"{name}/ours": measure(cycle(model.kinematics), **kw),
        f"{name}/ours:computeJointJacobians": measure(cycle(lambda q: pin.computeJointJacobians(m.pin_model, m.data, q)), **kw),
        f"{name}/ours:kernel": measure(lambda: marker_kinematics(*kernel_args), **kw),
        f"{name}/pin_get": measure(cycle(baseline.get), **kw),
        f"{name}/pin_compute": measure(cycle(baseline.compute), **kw),
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=4000, help="timed calls per run")
    parser.add_argument("--runs", type=int, default=5, help="runs (their median spread shows the noise)")
    parser.add_argument("--warmup", type=int, default=500, help="untimed calls first")
    parser.add_argument("--sweep", action="store_true", help="also the DOF sweep of chains (4-26 DOF)")
    parser.add_argument("--save", metavar="OUT.json", help="write the results as JSON")
    parser.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"), help="compare two saved runs and exit")
    args = parser.parse_args()
    if args.compare:
        print(compare(*args.compare))
        return

    scene_list = [("index_finger", scenes.index_finger()), *scenes.hand_scenes()]
    if args.sweep:
        scene_list += [(f"chain{n}", scenes.chain(n)) for n in scenes.DOF_SWEEP]
    results: dict[str, Stats] = {}
    rows = []
    for name, model in scene_list:
        r = bench_scene(name, model, args)
        results.update(r)
        ours = r[f"{name}/ours"]
        for case in ("ours", "ours:computeJointJacobians", "ours:kernel", "pin_get", "pin_compute"):
            s = r[f"{name}/{case}"]
            rows.append(
                [name, f"{model.nv}/{model.n_markers}", case, s.median_us, s.best_us, s.p95_us, s.p99_us, s.median_us / ours.median_us]
            )
    print(f"`{command_line()}`\n")
    print(table(["scene", "nv/M", "case", "median µs", "best run µs", "p95 µs", "p99 µs", "× ours"], rows))
    if args.save:
        save(args.save, results)


if __name__ == "__main__":
    main()
