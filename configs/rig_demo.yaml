# turbid3d rig: small and fast, for the demo and the tests.
# The paper's geometry (configs/rig_paper.yaml) scaled down in resolution: the same
# 75 mm baselines, the same fields of view, 320 x 240 cameras and a 256-column projector.
#
# Units: mm, px. The rig frame has the projector's centre at its origin, x right,
# y down, z forward (OpenCV). Later stages work in camera 1's frame; the simulator
# converts this nominal placement into the true calibration (calibration_true.yaml).
name: demo

cameras:
  cam1:
    serial: "DEMO-A"                # serial number: capture.yaml and calibrate carry it, so swapped stacks are refused
    resolution: [320, 240]          # width, height (px)
    focal_px: [515.0, 515.0]        # fx, fy in water (px); 6 mm lens behind a flat port, scaled
    principal_px: [159.5, 119.5]    # cx, cy (px, pixel-centre convention)
    # OpenCV k1 k2 p1 p2 k3: the flat port's refraction as radial distortion
    # (research/optics.md §6: k1 = (n^2-1)/2, k2 = 3(n^2-1)^2/8, k3 = 5(n^2-1)^3/16).
    distortion: [0.388, 0.226, 0.0, 0.0, 0.147]
    position_mm: [-75.0, 0.0, 0.0]  # 75 mm left of the projector
    rotation_deg: [0.0, 4.8, 0.0]   # rx, ry, rz; R = Rz Ry Rx. ry > 0 toes in towards +x (aim ~0.9 m)
  cam2:
    serial: "DEMO-B"
    resolution: [320, 240]
    focal_px: [515.0, 515.0]
    principal_px: [159.5, 119.5]
    distortion: [0.388, 0.226, 0.0, 0.0, 0.147]
    position_mm: [75.0, 0.0, 0.0]   # mirrored about the projector
    rotation_deg: [0.0, -4.8, 0.0]

projector:
  resolution: [256, 200]            # columns, rows
  focal_px: [410.0, 410.0]          # in water
  principal_px: [127.5, 99.5]
  distortion: [0.388, 0.226, 0.0, 0.0, 0.147]
  position_mm: [0.0, 0.0, 0.0]      # the projector defines the rig frame
  rotation_deg: [0.0, 0.0, 0.0]
  line_blur_px: 0.5                 # optics blur of a projected line, Gaussian sigma (projector px)

sensor:                             # EMVA 1288 figures of a Sony IMX273 (research/optics.md §5.1)
  bit_depth: 12                     # 8, 10, 12, 14 or 16; stacks are stored as uint16 (uint8 for 8)
  full_well_e: 10500                # saturation capacity (e-); with bit_depth the gain that
                                    # the predicted depth uncertainty (shot noise) uses
  read_noise_e: 2.2                 # temporal dark noise (e- rms)
  prnu: 0.007                       # photo-response non-uniformity (fraction)
  dsnu_e: 1.0                       # dark-signal non-uniformity (e- rms)
  black_level_dn: 4                 # offset (DN)
  white_level_e: 8000               # e- from a fully lit white Lambertian plane at 1 m, clear water

board:                              # calibration board (DESIGN §2)
  kind: marked_checkerboard         # or checkerboard (plain)
  inner_corners: [9, 6]             # columns, rows of inner corners
  square_mm: 25.0
  marker_square: [3, 2]             # (a, b) of the partly filled white square; (a + b) must be odd
  marker_fill: 0.5                  # fraction of that square filled black (its left part)
  white_albedo: 0.85
  black_albedo: 0.05

sequences:
  graycode:                         # each bit with its inverse, then all-white and all-black
    columns: true
    rows: true
  line_sweep:
    width_px: 1.0                   # line width (projector columns)
    step_px: 1.0                    # advance per frame (columns); a step much wider than the line
                                    # (1 px line, 2 px step) leaves peaks too narrow to place
                                    # between frames: scan warns (pipeline.md §1)
    start_px: 0.0                   # first line centre (column)
    stop_px: null                   # last line centre; null = the last column
    lines_per_frame: 1              # > 1: several lines per frame, spacing_px apart (docs/sequences.md)
    spacing_px: 0.0
    reverse: false                  # true: the same columns lit from stop_px down to start_px

processing:
  scan:
    peaks: 2                        # K strongest peaks per pixel (1..4)
    threshold: auto                 # auto: threshold_sigma x the capture's measured noise; or DN
    threshold_sigma: 6.0
    interpolator: gaussian          # gaussian | parabolic | centroid (the last two peak-lock, pipeline.md §1)
  triangulate:
    depth_min_mm: 300.0             # depth gate (z in camera 1's frame)
    depth_max_mm: 2000.0            # scan -c and process also search only the frames it allows
    indirect_ratio: 20.0            # indirect-light test (docs/pipeline.md): a candidate at the
                                    # projector pixel of one 20x brighter is glow; 0 turns it off
    indirect_min_px: 3.0            # camera px: nearer candidates of one projector pixel are one spot
    indirect_glow_mrad: 15.0        # glow around a bright object: a 20x stronger candidate of the
                                    # same projector column this near (any row) explains it; 0 off;
                                    # out to 4x as far, one 20 (d/reach)^2 x stronger at its depth
  crosscheck:
    t_mm: auto                      # Close/Far threshold (mm), or auto: from the calibration
                                    # (scaled: 11.9 mm at the working distance here; fixed: t_sigma
                                    # x the column floor of both cameras there, 11.1 mm)
    t_mode: scaled                  # scaled: t(z) = t_sigma x the column floor of both cameras
                                    # (as z^2) with a pixel's footprint (as z) at each pair's
                                    # depth z; a t_mm in mm scales it to hold at the working
                                    # distance | fixed: t_mm at every depth (the paper)
                                    # | depth: t(Z) from each candidate's predicted uncertainty
                                    # (a rig file without t_mode gets fixed)
    t_sigma: 6.0                    # multiples of the predicted uncertainty (depth; and auto t_mm)
    neighbourhood_px: 1             # search camera 2's pixel and its neighbours within this radius
                                    # (with --fuse also the window a partner is averaged from where that pixel has none)
    surface_check: true             # demote a Trusted1 point a projector column or more off the
                                    # robust local surface of its camera's Trusted1 neighbours (or
                                    # whose match is, in the other camera) to Untrusted3: the
                                    # coincident wrong pairs at the detection limit (core.surface)
