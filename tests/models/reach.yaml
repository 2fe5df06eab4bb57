# A robot finger of ours (reach.urdf): abduction, then two flexions; the elbow turns ±180° and carries a long link
# with markers only, so the turn of those markers about it, and of the base with its markers about the abduction, are
# conventions the markers cannot tell: a joint solve can drift far along both (`identifiability.on_conventions`).
name: reach
urdf: reach.urdf
base:
  link: mount
  mode: fixed
  prior: {xyz: [0, 0, 0], rpy: [0, 0, 0], std_xyz: 0.02, std_rot: 0.2}
segments:
  - {joint: elbow, axis: [0, 0, -1], init: 0.16, min: 0.1, max: 0.22, std: 0.02}
markers:
  b1: {link: mount, offset: [0.03, 0.02, 0.25], std: 0.01}
  b2: {link: mount, offset: [0.03, -0.02, 0.30], std: 0.01}
  b3: {link: mount, offset: [-0.03, 0.02, 0.31], std: 0.01}
  k1: {link: knuckle, offset: [0.0, -0.02, 0.02], std: 0.01}
  u1: {link: upper, offset: [0.015, -0.02, -0.05], std: 0.01}
  u2: {link: upper, offset: [-0.015, -0.02, -0.12], std: 0.01}
  l1: {link: lower, offset: [0.012, -0.01, -0.06], std: 0.01}
  l2: {link: lower, offset: [-0.01, -0.01, -0.15], std: 0.01}
noise: {marker_std: 0.002, jerk_psd: 1.0e3}
