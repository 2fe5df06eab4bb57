"""Calibrate the index finger from a recording, then track the recording with the calibrated model.

The recording is simulated with a finger 15 % longer than the plugin's priors, as a subject would be.
Run: python examples/calibrate_and_track.py
"""

from __future__ import annotations

import numpy as np

import artic_est as ae


def main() -> None:
    """Calibrate, track, and print what the calibration found and how well the track follows."""
    model = ae.MarkerModel.from_plugin("index_finger")
    truth_p = model.p.copy()
    truth_p[model.params.segments] *= 1.15  # a subject with longer phalanges
    data, truth = ae.simulate(model, seconds=10.0, rate=480.0, noise=0.003, occlusion=0.1, seed=2, params=truth_p)

    # the whole recording (the filter-likelihood fit, what `artic-est calibrate` does); frames=20 for the paper's
    calib = ae.calibrate(model, data.markers, frames="all", times=data.times)  # (T, M, 3) m, NaN = missing
    for name in model.params.names[model.params.segments]:
        i = model.params.index(name)
        print(f"{name}: prior {1000 * model.p[i]:.1f} mm -> {1000 * calib.params[i]:.1f} ± {1000 * calib.std[i]:.1f} mm "
              f"(truth {1000 * truth_p[i]:.1f} mm)")

    ekf = ae.JerkEKF(calib.model)
    errors = []
    for t, frame, q_true in zip(data.times, data.markers, truth.q):
        est = ekf.step(t, frame)  # est.q, est.q_std, est.used
        if t > 0.5:
            errors.append(calib.model.difference(q_true, est.q))
    rmse = np.degrees(np.sqrt(np.mean(np.square(errors), axis=0)))
    print("tracking RMSE [deg]: " + ", ".join(f"{n} {e:.2f}" for n, e in zip(calib.model.joint_names, rmse)))


if __name__ == "__main__":
    main()
