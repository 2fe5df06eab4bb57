# glove.yaml plus soft couplings DIP ~ 2/3 PIP (std 0.1 rad) on the four fingers, a prior in the
# filter and in calibration. With two glove markers per finger the PIP/DIP split and the
# intermediate length are otherwise left to the priors; the coupling decides them instead.
# Every figure made with this file is labelled "coupled". The thumb has none: its IP marker
# (thumb_middle) and tip marker see CMC + MCP and IP separately, and IP ~ MCP is no firmer a
# rule than the data.
name: hand_glove_coupled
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
couplings:                             # q[joint] ~ ratio * q[follows], std [rad]
  - {joint: index_dip,  follows: index_pip,  ratio: 0.667, std: 0.1}
  - {joint: middle_dip, follows: middle_pip, ratio: 0.667, std: 0.1}
  - {joint: ring_dip,   follows: ring_pip,   ratio: 0.667, std: 0.1}
  - {joint: little_dip, follows: little_pip, ratio: 0.667, std: 0.1}
rates: {predict_hz: 1000}
