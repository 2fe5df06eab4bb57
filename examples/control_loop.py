"""Use the filter inside a control loop: predict at 1 kHz, update when a 480 Hz marker frame arrives.

Run: python examples/control_loop.py [--seconds 2]
"""

from __future__ import annotations

import argparse

import numpy as np

import artic_est as ae


def main(seconds: float = 2.0) -> float:
    """Track a simulated finger the way a controller would; returns the RMS MCP-flexion error [rad]."""
    model = ae.MarkerModel.from_plugin("index_finger")
    markers, truth = ae.simulate(model, seconds=seconds, rate=480.0, noise=0.003, occlusion=0.1, seed=1)
    ekf = ae.JerkEKF(model)
    ekf.warm_up()  # the compiled kernels loaded now, not at the first frame
    flexion = model.joint_tangent_index("mcp_flex")
    errors = []
    next_frame = 0
    for tick in range(int(seconds * 1000)):  # the controller's 1 kHz clock
        now = tick / 1000.0
        while next_frame < len(markers) and markers.times[next_frame] <= now:
            est = ekf.step(markers.times[next_frame], markers.markers[next_frame])
            next_frame += 1
        if not ekf.initialized:
            continue
        est = ekf.predict(now)  # the estimate the controller uses at this tick
        true_q = truth.q[min(np.searchsorted(truth.time, now), len(truth.time) - 1)]
        if now > 0.5:
            errors.append(model.difference(true_q, est.q)[flexion])
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(f"MCP flexion at 1 kHz: RMS error {np.degrees(rms):.2f} deg, last std {np.degrees(est.q_std[flexion]):.2f} deg")
    return rms


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=2.0)
    main(parser.parse_args().seconds)
