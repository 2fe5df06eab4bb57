# A thumb no plugin resembles (thumb.urdf): its joints move unlike one another, and its IP joint has one marker.
name: thumb
urdf: thumb.urdf
base:
  link: trapezium
  mode: fixed
  prior: {xyz: [0.3, 0.1, 0.2], rpy: [0.2, 0, 0.5], std_xyz: 0.05, std_rot: 0.5}
joints: [cmc_fe, cmc_aa, mp, ip]
segments:
  - {joint: mp, axis: [0, 0, 1], init: 0.045, min: 0.025, max: 0.07, std: 0.01}
  - {joint: ip, axis: [0, 0, 1], init: 0.032, min: 0.015, max: 0.05, std: 0.01}
markers:
  b1: {link: trapezium, offset: [0.01, -0.012, 0.0], std: 0.01}
  b2: {link: trapezium, offset: [0.01, 0.012, -0.01], std: 0.01}
  t1: {link: meta, offset: [-0.009, 0.004, 0.015], std: 0.01}
  t2: {link: meta, offset: [-0.009, -0.004, 0.035], std: 0.01}
  t3: {link: prox, offset: [-0.008, 0.003, 0.010], std: 0.01}
  t4: {link: prox, offset: [-0.008, -0.003, 0.024], std: 0.01}
  t5: {link: dist, offset: [-0.006, 0.0, 0.018], std: 0.01}
noise: {marker_std: 0.002, jerk_psd: 3.0e3}
rates: {predict_hz: 1000}
