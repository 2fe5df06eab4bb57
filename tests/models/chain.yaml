urdf: chain.urdf
base: {mode: fixed, prior: {xyz: [0.1, -0.2, 0.3], rpy: [0.3, -0.2, 1.0], std_xyz: 0.05, std_rot: [0.3, 0.3, 0.5]}}
joints: [j_rev, j_pri, j_cont]
segments:
  - {joint: j_pri, axis: [1, 0, 0.2], init: 0.05, min: 0.01, max: 0.1, std: 0.01}
  - {joint: j_cont, axis: [0, 1, 0], init: 0.03, min: 0.0, max: 0.1, std: 0.01}
noise: {marker_std: 0.002, jerk_psd: {j_rev: 1e4, j_pri: 10}}
