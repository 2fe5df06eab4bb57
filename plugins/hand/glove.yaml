# The real Qualisys glove (../../../shared/data/real/qualisys_glove_grasp.tsv, see its SOURCES.md):
# the hand of model.yaml (urdf/hand.urdf) with the glove's 13 markers instead of the dense set:
# `hand_top`, `hand_left`, `hand_right` on the dorsum, and per finger `<finger>_middle` over the
# PIP joint (thumb: over the IP joint; on the distal end of the proximal phalanx) and
# `<finger>_tip` on the distal phalanx near the fingertip.
# First guesses, none fitted to one subject (calibration fits the segment lengths and every marker
# offset, prior std 10 mm): the dorsum from SOURCES.md (hand_top over the 3rd metacarpal) and the
# glove's layout (qualisys_glove_marker_layout.png: hand_right straight proximal of hand_top at the
# metacarpal bases, hand_left ~32 mm radial of it; the picture draws the pair one metacarpal
# further ulnar, but IK on the recording puts hand_right at the centre of the four fingers, i.e.
# over the 3rd metacarpal); the fingers from average adult anatomy (the model's bone lengths:
# `<finger>_middle` at the PIP, `<finger>_tip` at the end of the distal segment). Markers sit
# 8-18 mm dorsal of the bone axis (glove, marker base and a ~6 mm marker radius).
# With two markers per finger the data see where the tip marker is relative to the PIP marker
# but not how that span splits between the intermediate phalanx and the tip marker's offset, nor
# PIP against DIP flexion: the intermediate length (the `<finger>_dip` segment) and the PIP/DIP
# split are left to the priors (glove_coupled.yaml adds the DIP ~ 2/3 PIP coupling).
name: hand_glove
urdf: ../../urdf/hand.urdf
base:
  link: palm
  mode: floating                       # tracked free flyer; the prior only seeds the first pose
  prior: {xyz: [0, 0, 0], rpy: [0, 0, 0], std_xyz: 0.05, std_rot: 0.5}
joints: [index_mcp_abd, index_mcp_flex, index_pip, index_dip,
         middle_mcp_abd, middle_mcp_flex, middle_pip, middle_dip,
         ring_mcp_abd, ring_mcp_flex, ring_pip, ring_dip,
         little_mcp_abd, little_mcp_flex, little_pip, little_dip,
         thumb_cmc_abd, thumb_cmc_flex, thumb_mcp, thumb_ip]
segments:                              # calibrated joint-origin translations: length * axis in the parent link [m]
  - {joint: index_pip,  axis: [1, 0, 0], init: 0.045, min: 0.025, max: 0.070, std: 0.01}   # index proximal phalanx
  - {joint: index_dip,  axis: [1, 0, 0], init: 0.025, min: 0.012, max: 0.045, std: 0.01}   # index intermediate
  - {joint: middle_pip, axis: [1, 0, 0], init: 0.049, min: 0.025, max: 0.075, std: 0.01}
  - {joint: middle_dip, axis: [1, 0, 0], init: 0.031, min: 0.015, max: 0.050, std: 0.01}
  - {joint: ring_pip,   axis: [1, 0, 0], init: 0.045, min: 0.025, max: 0.070, std: 0.01}
  - {joint: ring_dip,   axis: [1, 0, 0], init: 0.030, min: 0.015, max: 0.050, std: 0.01}
  - {joint: little_pip, axis: [1, 0, 0], init: 0.037, min: 0.020, max: 0.060, std: 0.01}
  - {joint: little_dip, axis: [1, 0, 0], init: 0.021, min: 0.010, max: 0.040, std: 0.01}
  - {joint: thumb_mcp,  axis: [1, 0, 0], init: 0.046, min: 0.030, max: 0.070, std: 0.01}   # thumb metacarpal
  - {joint: thumb_ip,   axis: [1, 0, 0], init: 0.036, min: 0.020, max: 0.055, std: 0.01}   # thumb proximal phalanx
markers:                               # name -> parent link, offset in that link's frame [m], prior std [m]
  hand_top:      {link: palm,            offset: [0.064,  0.000, 0.018], std: 0.01}
  hand_left:     {link: palm,            offset: [0.020,  0.032, 0.018], std: 0.01}
  hand_right:    {link: palm,            offset: [0.020,  0.000, 0.018], std: 0.01}
  thumb_middle:  {link: thumb_proximal,  offset: [0.036, 0, 0.012], std: 0.01}
  thumb_tip:     {link: thumb_distal,    offset: [0.029, 0, 0.008], std: 0.01}
  index_middle:  {link: index_proximal,  offset: [0.045, 0, 0.012], std: 0.01}
  index_tip:     {link: index_distal,    offset: [0.018, 0, 0.008], std: 0.01}
  middle_middle: {link: middle_proximal, offset: [0.049, 0, 0.012], std: 0.01}
  middle_tip:    {link: middle_distal,   offset: [0.020, 0, 0.008], std: 0.01}
  ring_middle:   {link: ring_proximal,   offset: [0.045, 0, 0.012], std: 0.01}
  ring_tip:      {link: ring_distal,     offset: [0.020, 0, 0.008], std: 0.01}
  little_middle: {link: little_proximal, offset: [0.037, 0, 0.012], std: 0.01}
  little_tip:    {link: little_distal,   offset: [0.017, 0, 0.008], std: 0.01}
noise:
  marker_std: 0.003                    # m
  # Jerk PSD: model.yaml's, chosen there by simulation of the dense set (see its comment).
  jerk_psd:
    index_mcp_abd: 100
    index_mcp_flex: 1.0e4
    index_pip: 1.0e4
    index_dip: 100
    middle_mcp_abd: 100
    middle_mcp_flex: 1.0e4
    middle_pip: 1.0e4
    middle_dip: 100
    ring_mcp_abd: 100
    ring_mcp_flex: 1.0e4
    ring_pip: 1.0e4
    ring_dip: 100
    little_mcp_abd: 100
    little_mcp_flex: 1.0e4
    little_pip: 1.0e4
    little_dip: 100
    thumb_cmc_abd: 300
    thumb_cmc_flex: 100
    thumb_mcp: 100
    thumb_ip: 1000
    base_xyz: 3                        # m^2/s^5
    base_rot: 300                      # rad^2/s^5
rates: {predict_hz: 1000}
