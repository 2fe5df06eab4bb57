# A human right hand (urdf/hand.urdf): floating palm, four fingers (MCP saddle, PIP, DIP) and a
# thumb (CMC saddle, MCP, IP): 20 joints, nv = 26 with the base. Average adult sizes.
# Frames: x distal along each bone, z dorsal, y radial (towards the thumb); flexion positive
# about +y (the tip moves palmar); finger abduction positive away from the middle finger.
# Dense research marker set: 3 on the dorsum, one on each phalanx (thumb: metacarpal, proximal,
# distal), 6-8 mm dorsal of the bone axis: 18 markers.
name: hand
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
  # prior std 5 mm: a researcher places each marker on the dorsal midline of its bone
  mc2_head:            {link: palm,                offset: [0.072,  0.021, 0.012], std: 0.005}
  mc5_head:            {link: palm,                offset: [0.062, -0.032, 0.010], std: 0.005}
  mc3_base:            {link: palm,                offset: [0.022,  0.000, 0.014], std: 0.005}
  index_proximal:      {link: index_proximal,      offset: [0.0225, 0, 0.008], std: 0.005}
  index_intermediate:  {link: index_intermediate,  offset: [0.0125, 0, 0.007], std: 0.005}
  index_distal:        {link: index_distal,        offset: [0.009,  0, 0.006], std: 0.005}
  middle_proximal:     {link: middle_proximal,     offset: [0.0245, 0, 0.008], std: 0.005}
  middle_intermediate: {link: middle_intermediate, offset: [0.0155, 0, 0.007], std: 0.005}
  middle_distal:       {link: middle_distal,       offset: [0.010,  0, 0.006], std: 0.005}
  ring_proximal:       {link: ring_proximal,       offset: [0.0225, 0, 0.008], std: 0.005}
  ring_intermediate:   {link: ring_intermediate,   offset: [0.015,  0, 0.007], std: 0.005}
  ring_distal:         {link: ring_distal,         offset: [0.010,  0, 0.006], std: 0.005}
  little_proximal:     {link: little_proximal,     offset: [0.0185, 0, 0.008], std: 0.005}
  little_intermediate: {link: little_intermediate, offset: [0.0105, 0, 0.007], std: 0.005}
  little_distal:       {link: little_distal,       offset: [0.0085, 0, 0.006], std: 0.005}
  thumb_metacarpal:    {link: thumb_metacarpal,    offset: [0.023,  0, 0.008], std: 0.005}
  thumb_proximal:      {link: thumb_proximal,      offset: [0.018,  0, 0.007], std: 0.005}
  thumb_distal:        {link: thumb_distal,        offset: [0.0145, 0, 0.006], std: 0.005}
noise:
  marker_std: 0.003                    # m
  # Jerk PSD per joint [rad^2/s^5] and base [m^2/s^5, rad^2/s^5], chosen by simulation (simulate():
  # 5 seeds x 6 s, 480 Hz, 3 mm noise, 10 % occlusion; RMSE after 0.5 s, per joint class, grid
  # 1-3-10-...): the lowest-RMSE value per class, and among values within 5 % of that lowest RMSE
  # the largest (a less confident filter on motion that is not the simulator's). RMSE argmin ->
  # chosen: mcp_abd 30 -> 100, mcp_flex 1e3 -> 1e4, pip 1e3 -> 1e4, dip 30 -> 100,
  # thumb_cmc_abd 100 -> 300, thumb_cmc_flex 30 -> 100, thumb_mcp 30 -> 100, thumb_ip 300 -> 1e3,
  # base_xyz 1 -> 3, base_rot 100 -> 300. All joints: RMSE 5.14 deg (argmin set 5.06 deg),
  # 2-sigma coverage 0.95 (per joint 0.90-0.98; the argmin set: thumb joints down to 0.76).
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
