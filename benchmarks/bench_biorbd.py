"""JerkEKF beside biorbd's KalmanReconsMarkers on the same model and the same simulated recordings.

biorbd (`pip install biorbd`, not a project dependency) gets the model as a .bioMod written from
the MarkerModel (one segment per joint, RT from the Pinocchio joint placements, the rotation axis
of an unaligned joint turned onto z; a floating base as `translations xyz rotations xyz`); its
markers must equal `model.positions(q)` to 1e-9 at random q before anything runs.

Both filters use the same [q, qd, qdd] white-jerk model. biorbd has one measurement-noise knob,
`noiseFactor` (R = noiseFactor·I against a unit jerk density; ours has jerk_psd and marker_std
from the config: its ratio marker_std²/jerk_psd = 0.003²/2e4 = 4.5e-10), and `errorFactor`
(initial P). biorbd is tuned on each recording against the truth: the noiseFactor grid, then the
errorFactor grid, keeping the lowest RMSE over all joints ("tuned"); and, like a user would,
on other recordings (`--train-seeds`, same settings) then run on this one ("held-out").
Ours runs as configured (or with `--jerk-psd`), and with its jerk scale tuned without the truth
by `tune_jerk_psd` (maximum likelihood of its own innovations, as `artic-est track` does) on the
first `--tune-seconds` of the recording. Occluded
markers: biorbd treats NaN and 0 alike as missing (checked in its source and here).
RMSE per joint over frames with t >= 0.5 s (both filters converge in the first half second).
Speed: µs per frame, each call timed; for biorbd the reconstructFrame call alone and with
building its NodeSegment list from the numpy frame.

`--fixture PATH` writes biorbd's tuned figures for tests/test_biorbd_fixture.py.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import tune_jerk_psd

import scenes
from timing import Stats, command_line, compare, save, table

WINDOW_START_S = 0.5
NOISE_FACTORS = np.logspace(-10, -6, 17)
ERROR_FACTORS = (1e-7, 1e-5, 1e-3, 1e-1)
EQUIVALENCE_TOL_M = 1e-9
HAND_SECONDS = 3.0  # biorbd takes ~1-2 ms per hand frame: a short recording and a coarse grid

try:
    import biorbd
except ImportError:  # pragma: no cover - told at run time
    biorbd = None


# the model as a bioMod ------------------------------------------------------------------------


def _axis_frame(joint) -> tuple[str, np.ndarray]:
    """Rotation letter of a Pinocchio revolute joint and the rotation C taking biorbd's segment frame to the joint frame."""
    name = joint.shortname()
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return name[-1].lower(), np.eye(3)
    if name == "JointModelRevoluteUnaligned":
        axis = np.asarray(joint.extract().axis, float)
        return "z", pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis).matrix()
    raise ValueError(f"joint type {name} has no bioMod segment here; use revolute joints")


def _rt(rotation: np.ndarray, translation: np.ndarray) -> str:
    rows = np.vstack([np.hstack([rotation, translation[:, None]]), [0.0, 0.0, 0.0, 1.0]])
    return "    RTinMatrix 1\n    RT\n" + "\n".join("        " + " ".join(f"{v:.17g}" for v in row) for row in rows) + "\n"


def biomod_text(model) -> str:
    """The MarkerModel (current parameters) as bioMod text: segment 'root', then one segment per joint."""
    pm = model.pin_model
    first = 2 if model.floating else 1
    frames = {0: np.eye(3)}  # joint id -> C (biorbd segment frame expressed in the joint frame)
    names = {0: "root"}
    if model.floating:
        frames[1], names[1] = np.eye(3), "root"
        out = ["version 4\n\nsegment root\n    translations xyz\n    rotations xyz\nendsegment\n"]
    else:
        base = model.base_pose()
        out = ["version 4\n\nsegment root\n" + _rt(base.rotation, base.translation) + "endsegment\n"]
    for j in range(first, pm.njoints):
        letter, c = _axis_frame(pm.joints[j])
        parent = pm.parents[j]
        placement = pm.jointPlacements[j]
        c_parent = frames[parent]
        frames[j], names[j] = c, pm.names[j]
        rotation = c_parent.T @ placement.rotation @ c
        translation = c_parent.T @ placement.translation
        out.append(
            f"segment {pm.names[j]}\n    parent {names[parent]}\n" + _rt(rotation, translation) + f"    rotations {letter}\nendsegment\n"
        )
    for marker, offset in zip(model.config.markers, model.p[model.params.offsets].reshape(-1, 3)):
        frame = pm.frames[pm.getFrameId(marker.link, pin.BODY)]
        local = frames[frame.parentJoint].T @ frame.placement.act(offset)
        position = " ".join(f"{v:.17g}" for v in local)
        out.append(f"marker {marker.name}\n    parent {names[frame.parentJoint]}\n    position {position}\nendmarker\n")
    return "\n".join(out)


def biorbd_q(model, q: np.ndarray) -> np.ndarray:
    """Our q (nq,) as biorbd's generalized coordinates (floating base: xyz, then XYZ Euler angles)."""
    if not model.floating:
        return np.asarray(q, float).copy()
    euler = Rotation.from_quat(q[3:7]).as_euler("XYZ")  # R = Rx Ry Rz: biorbd's 'rotations xyz'
    return np.concatenate([q[:3], euler, q[7:]])


def load_biorbd(model, folder: Path):
    """Write the bioMod, load it and check its markers equal ours at random q; returns the biorbd model."""
    path = folder / f"{model.config.name}.bioMod"
    path.write_text(biomod_text(model))
    bmodel = biorbd.Model(str(path))
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(10):
        q = model.random_configuration(rng)
        if model.floating:
            q[:3] += rng.normal(0, 0.05, 3)
            q[3:7] = Rotation.random(random_state=rng.integers(1 << 31)).as_quat()
        theirs = np.array([m.to_array() for m in bmodel.markers(biorbd_q(model, q))])
        worst = max(worst, float(np.abs(theirs - model.positions(q)).max()))
    if worst > EQUIVALENCE_TOL_M:
        raise RuntimeError(f"{path}: biorbd's markers differ from model.positions(q) by {worst:.2e} m")
    return bmodel, worst


# the two filters ------------------------------------------------------------------------------


def run_biorbd(bmodel, markers: np.ndarray, rate: float, noise_factor: float, error_factor: float):
    """biorbd's EKF over the frames; returns q (T, nq_biorbd), reconstructFrame µs (T,), µs with the NodeSegment list (T,)."""
    kalman = biorbd.KalmanReconsMarkers(bmodel, biorbd.KalmanParam(rate, noise_factor, error_factor))
    q, qd, qdd = biorbd.GeneralizedCoordinates(bmodel), biorbd.GeneralizedVelocity(bmodel), biorbd.GeneralizedAcceleration(bmodel)
    out = np.empty((len(markers), bmodel.nbQ()))
    call_us, total_us = np.empty(len(markers)), np.empty(len(markers))
    clock = time.perf_counter
    node = biorbd.NodeSegment
    for k, frame in enumerate(markers):
        t0 = clock()
        nodes = [node(p) for p in frame]
        t1 = clock()
        kalman.reconstructFrame(bmodel, nodes, q, qd, qdd)
        t2 = clock()
        call_us[k], total_us[k] = 1e6 * (t2 - t1), 1e6 * (t2 - t0)
        out[k] = q.to_array()
    return out, call_us, total_us


def run_ours(model, times: np.ndarray, markers: np.ndarray):
    """JerkEKF over the frames; returns q (T, nq), q_std (T, nv), step µs (T,)."""
    ekf = JerkEKF(model)
    q, q_std, us = np.empty((len(times), model.nq)), np.empty((len(times), model.nv)), np.empty(len(times))
    clock = time.perf_counter
    for k, (t, frame) in enumerate(zip(times, markers)):
        t0 = clock()
        est = ekf.step(t, frame)
        us[k] = 1e6 * (clock() - t0)
        q[k], q_std[k] = est.q, est.q_std
    return q, q_std, us


def joint_errors(model, q_est: np.ndarray, q_true: np.ndarray, biorbd_layout: bool = False) -> np.ndarray:
    """Error per tracked joint (T, n_joints) [rad]; biorbd's q has the joints after its 6 base coordinates."""
    truth = np.array([model.joint_values(q) for q in q_true])
    if biorbd_layout:
        est = q_est[:, 6:] if model.floating else q_est
    else:
        est = np.array([model.joint_values(q) for q in q_est])
    return est - truth


def rmse(errors: np.ndarray) -> np.ndarray:
    return np.sqrt((errors**2).mean(axis=0))


def tune_biorbd(model, bmodel, data, truth, window, noise_factors=NOISE_FACTORS, error_factors=ERROR_FACTORS):
    """Grid over noiseFactor, then errorFactor; the lowest RMSE over all joints wins. Returns (best, grid rows)."""
    grid = []

    def trial(nf, ef):
        q, call_us, total_us = run_biorbd(bmodel, data.markers, data.rate, nf, ef)
        per_joint = rmse(joint_errors(model, q, truth.q, biorbd_layout=True)[window])
        result = dict(noise_factor=float(nf), error_factor=float(ef), rmse_rad=per_joint, total=float(np.sqrt((per_joint**2).mean())))
        result.update(call_us=call_us, total_us=total_us)
        grid.append(result)
        return result

    best = min((trial(nf, ERROR_FACTORS[1]) for nf in noise_factors), key=lambda r: r["total"])
    for ef in error_factors:
        if ef != best["error_factor"]:
            r = trial(best["noise_factor"], ef)
            best = r if r["total"] < best["total"] else best
    return best, grid


def with_jerk_psd(model, spec: str | None):
    """The model with its jerk_psd replaced: a number for every joint, or 'joint=value,...'."""
    if not spec:
        return model
    psd = dict(model.config.jerk_psd)
    if "=" in spec:
        for item in spec.split(","):
            name, value = item.split("=")
            psd[name.strip()] = float(value)
    else:
        psd.update({j: float(spec) for j in model.joint_names})
    return model.with_params(model.p, jerk_psd=psd)


def held_out_noise_factor(model, bmodel, settings: dict, seeds: list[int]) -> float:
    """biorbd's noiseFactor tuned on other recordings (same settings, other seeds): the lowest mean RMSE."""
    recordings = [simulate(model, **{**settings, "seed": s}) for s in seeds]
    scores = []
    for nf in NOISE_FACTORS:
        total = 0.0
        for data, truth in recordings:
            q, _, _ = run_biorbd(bmodel, data.markers, data.rate, nf, ERROR_FACTORS[1])
            total += float(np.sqrt((rmse(joint_errors(model, q, truth.q, biorbd_layout=True)[truth.time >= WINDOW_START_S]) ** 2).mean()))
        scores.append(total / len(recordings))
    return float(NOISE_FACTORS[int(np.argmin(scores))])


def ours_figures(model, data, truth, window) -> dict:
    """RMSE [rad] and 2σ coverage per joint of the JerkEKF, and its µs per step."""
    q, q_std, us = run_ours(model, data.times, data.markers)
    err = joint_errors(model, q, truth.q)[window]
    std = np.column_stack([q_std[:, model.joint_tangent_index(j)] for j in model.joint_names])[window]
    return dict(rmse_rad=rmse(err), coverage=(np.abs(err) <= 2 * std).mean(axis=0), us=us[1:])  # step 0 is the IK start


def run_case(model, bmodel, settings: dict, held_out_nf: float | None = None, tune_s: float = 0.0, **grid) -> dict:
    """One recording: ours as configured, ours with the jerk scale tuned by maximum likelihood, biorbd tuned."""
    data, truth = simulate(model, **settings)
    window = truth.time >= WINDOW_START_S
    case = dict(settings=settings, ours=ours_figures(model, data, truth, window), tuned=None, held_out=None)
    if tune_s > 0:
        tuned, scale = tune_jerk_psd(model, data.head(tune_s))
        case["tuned"] = dict(ours_figures(tuned, data, truth, window), scale=scale, tune_s=tune_s)
    best, trials = tune_biorbd(model, bmodel, data, truth, window, **grid)
    case["biorbd"] = best
    case["biorbd_per_joint_best"] = np.min([g["rmse_rad"] for g in trials], axis=0)
    if held_out_nf is not None:
        q_held, _, _ = run_biorbd(bmodel, data.markers, data.rate, held_out_nf, ERROR_FACTORS[1])
        held = rmse(joint_errors(model, q_held, truth.q, True)[window])
        case["held_out"] = dict(noise_factor=held_out_nf, error_factor=ERROR_FACTORS[1], rmse_rad=held)
    return case


def print_case(model, case: dict) -> None:
    s, b, tuned, held = case["settings"], case["biorbd"], case["tuned"], case["held_out"]
    print(
        f"#### occlusion {s['occlusion']:.0%}, seed {s['seed']}: biorbd best noiseFactor {b['noise_factor']:.3g}"
        f" (= marker_std²/psd for psd {model.marker_std[0] ** 2 / b['noise_factor']:.0f}), errorFactor {b['error_factor']:.0e}"
        + (f"; ours ML-tuned on the first {tuned['tune_s']:g} s: jerk_psd × {tuned['scale']:.3g}" if tuned else "")
        + (f"; biorbd held-out noiseFactor {held['noise_factor']:.3g}" if held else "")
        + "\n"
    )
    headers = ["joint", "biorbd tuned °", "ours config °", "config / biorbd"]
    if tuned:
        headers += ["ours ML-tuned °", "ML-tuned / biorbd"]
    headers += ["biorbd best per joint °"]
    if held:
        headers += ["biorbd held-out °", "ours ML-tuned / held-out" if tuned else "ours / held-out"]
    headers += ["ours 2σ coverage"]
    rows = []
    for i, joint in enumerate(model.joint_names):
        theirs, ours = b["rmse_rad"][i], case["ours"]["rmse_rad"][i]
        row = [joint, np.degrees(theirs), np.degrees(ours), ours / theirs]
        if tuned:
            row += [np.degrees(tuned["rmse_rad"][i]), tuned["rmse_rad"][i] / theirs]
        row += [np.degrees(case["biorbd_per_joint_best"][i])]
        if held:
            row += [np.degrees(held["rmse_rad"][i]), (tuned or case["ours"])["rmse_rad"][i] / held["rmse_rad"][i]]
        row += [(tuned or case["ours"])["coverage"][i]]
        rows.append(row)
    print(table(headers, rows) + "\n")


def speed_row(name: str, model, case: dict) -> list:
    ours = Stats.of(case["ours"]["us"] * 1e-6, 5)
    call = Stats.of(case["biorbd"]["call_us"][1:] * 1e-6, 5)
    total = Stats.of(case["biorbd"]["total_us"][1:] * 1e-6, 5)
    return [
        name, f"{model.nv}/{model.n_markers}", ours.median_us, ours.p99_us, call.median_us, call.p99_us, total.median_us,
        call.median_us / ours.median_us,
    ]


def fixture(model, cases: list[dict], version: str, train_seeds: list[int]) -> dict:
    return {
        "description": (
            "biorbd KalmanReconsMarkers tuned on each recording (noiseFactor grid then errorFactor, lowest RMSE over"
            " all joints) on plugins/index_finger written as a bioMod (markers equal to 1e-9). Re-simulate with"
            " artic_est.sources.sim.simulate(model, **settings) and compare RMSE per joint over frames with"
            " time >= window_start_s. biorbd_held_out: its noiseFactor tuned on other seeds (train_seeds), then run on"
            " this recording. ours_when_written: the JerkEKF's figures when the file was written (information):"
            " 'ours' as configured, 'tuned' after tune_jerk_psd on the first tune_s seconds."
        ),
        "command": command_line(),
        "biorbd_version": version,
        "model": "plugins/index_finger",
        "joints": list(model.joint_names),
        "window_start_s": WINDOW_START_S,
        "cases": [
            {
                "settings": c["settings"],
                "biorbd": {
                    "noise_factor": c["biorbd"]["noise_factor"],
                    "error_factor": c["biorbd"]["error_factor"],
                    "rmse_rad": [round(float(v), 7) for v in c["biorbd"]["rmse_rad"]],
                },
                **(
                    {"biorbd_held_out": {
                        "train_seeds": train_seeds,
                        "noise_factor": c["held_out"]["noise_factor"],
                        "error_factor": c["held_out"]["error_factor"],
                        "rmse_rad": [round(float(v), 7) for v in c["held_out"]["rmse_rad"]],
                    }}
                    if c["held_out"] is not None
                    else {}
                ),  # fmt: skip
                "ours_when_written": {
                    key: {
                        "rmse_rad": [round(float(v), 7) for v in c[key]["rmse_rad"]],
                        "coverage_2sigma": [round(float(v), 4) for v in c[key]["coverage"]],
                        **({"jerk_scale": c[key]["scale"], "tune_s": c[key]["tune_s"]} if key == "tuned" else {}),
                    }
                    for key in ("ours", "tuned")
                    if c[key] is not None
                },
            }
            for c in cases
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="recording length [s]")
    parser.add_argument("--occlusion", type=float, nargs="+", default=[0.1, 0.5], help="occlusion ratios")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="simulation seeds")
    parser.add_argument(
        "--train-seeds", type=int, nargs="*", default=[10, 11, 12], help="seeds to tune biorbd on held-out recordings (none: skip)"
    )
    parser.add_argument("--tune-seconds", type=float, default=3.0, help="also ours with tune_jerk_psd on the first S s (0: skip)")
    parser.add_argument("--jerk-psd", help="override our jerk_psd: a number, or 'joint=value,...' (default: the plugin's)")
    parser.add_argument("--hands", action="store_true", help="also the 26-DOF hands (speed; one 3 s recording each, coarse grid)")
    parser.add_argument("--fixture", metavar="PATH", help="write biorbd's tuned figures as the unit-test fixture JSON")
    parser.add_argument("--save", metavar="OUT.json", help="write the speed results as JSON")
    parser.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"), help="compare two saved runs and exit")
    args = parser.parse_args()
    if args.compare:
        print(compare(*args.compare))
        return
    if biorbd is None:
        raise SystemExit("error: biorbd is not installed; run `pip install biorbd` (a benchmark dependency only)")
    print(f"`{command_line()}`  (biorbd {biorbd.__version__})\n")

    folder = Path(tempfile.mkdtemp(prefix="artic_est_biorbd_"))
    model = with_jerk_psd(scenes.index_finger(), args.jerk_psd)
    bmodel, worst = load_biorbd(model, folder)
    print(f"index finger: biorbd markers = model.positions(q) to {worst:.1e} m at 10 random q\n")
    cases = []
    for occlusion in args.occlusion:
        base = dict(seconds=args.seconds, rate=480.0, noise=0.003, occlusion=occlusion)
        held_out_nf = held_out_noise_factor(model, bmodel, base, args.train_seeds) if args.train_seeds else None
        for seed in args.seeds:
            settings = {**base, "seed": seed}
            case = run_case(model, bmodel, settings, held_out_nf, args.tune_seconds)
            cases.append(case)
            print_case(model, case)
    speed = [speed_row(f"index_finger occl {c['settings']['occlusion']:.0%} seed {c['settings']['seed']}", model, c) for c in cases]
    if args.hands:
        for name, hand in scenes.hand_scenes():
            bhand, worst = load_biorbd(hand, folder)
            print(f"{name}: biorbd markers = model.positions(q) to {worst:.1e} m\n")
            settings = dict(seconds=min(args.seconds, HAND_SECONDS), rate=480.0, noise=0.003, occlusion=0.1, seed=args.seeds[0])
            case = run_case(hand, bhand, settings, noise_factors=NOISE_FACTORS[::4], error_factors=())
            print(f"#### {name}: mean joint RMSE ° ours {np.degrees(case['ours']['rmse_rad']).mean():.3f}, biorbd tuned "
                  f"{np.degrees(case['biorbd']['rmse_rad']).mean():.3f} (noiseFactor {case['biorbd']['noise_factor']:.3g})\n")  # fmt: skip
            speed.append(speed_row(name, hand, case))
    print("### µs per frame (one prediction + one update; each call timed)\n")
    headers = ["case", "nv/M", "ours median", "ours p99", "biorbd median", "biorbd p99", "biorbd + NodeSegment list", "biorbd / ours"]
    print(table(headers, speed) + "\n")
    if args.fixture:
        with open(args.fixture, "w") as f:
            json.dump(fixture(model, cases, biorbd.__version__, args.train_seeds), f, indent=2)
            f.write("\n")
        print(f"wrote {args.fixture}")
    if args.save:
        results = {}
        for row, c in zip(speed, cases):
            results[f"{row[0]}/ours"] = Stats.of(c["ours"]["us"] * 1e-6, 5)
            results[f"{row[0]}/biorbd"] = Stats.of(c["biorbd"]["call_us"][1:] * 1e-6, 5)
        accuracy = [
            {
                "settings": c["settings"],
                "ours_rmse_rad": c["ours"]["rmse_rad"].tolist(),
                "biorbd_rmse_rad": c["biorbd"]["rmse_rad"].tolist(),
            }
            for c in cases
        ]
        save(args.save, results, {"accuracy": accuracy})


if __name__ == "__main__":
    main()
