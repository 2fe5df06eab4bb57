# The paper's index finger (Yun, Agarwal & Deshpande): MCP saddle + PIP + DIP, 7 markers.
# Frames: x distal along the finger, y lateral, z dorsal; flexion positive about +y.
name: index_finger
urdf: ../../urdf/index_finger.urdf     # relative to this file
base:
  link: metacarpal
  mode: fixed
  prior: {xyz: [0, 0, 0], rpy: [0, 0, 0], std_xyz: 0.05, std_rot: 0.5}
joints: [mcp_abd, mcp_flex, pip_flex, dip_flex]
segments:                    # calibrated joint-origin translations: length * axis in the parent link
  - {joint: pip_flex, axis: [1, 0, 0], init: 0.045, min: 0.02, max: 0.08, std: 0.01}   # proximal phalanx
  - {joint: dip_flex, axis: [1, 0, 0], init: 0.025, min: 0.01, max: 0.05, std: 0.01}   # intermediate phalanx
markers:                     # name -> parent link, offset in that link's frame (m), prior std (m)
  m1: {link: metacarpal,   offset: [0.020,  0.008, 0.010], std: 0.01}
  m2: {link: metacarpal,   offset: [0.045, -0.008, 0.010], std: 0.01}
  m3: {link: proximal,     offset: [0.012,  0.003, 0.009], std: 0.01}
  m4: {link: proximal,     offset: [0.032, -0.003, 0.008], std: 0.01}
  m5: {link: intermediate, offset: [0.007, -0.003, 0.007], std: 0.01}
  m6: {link: intermediate, offset: [0.018,  0.003, 0.007], std: 0.01}
  m7: {link: distal,       offset: [0.015,  0.000, 0.006], std: 0.01}   # distal phalanx ~20 mm
noise:
  marker_std: 0.003          # m
  jerk_psd: 3.0e3            # rad^2/s^5 per joint; `track` rescales it to each recording (maximum likelihood)
rates: {predict_hz: 1000}
