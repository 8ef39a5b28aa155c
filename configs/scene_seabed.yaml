# turbid3d scene: a seabed survey, not the paper's scene: a textured seabed tilted towards
# the rig, a polished sphere, a dark pipe and a bright panel in open water. The water and
# acquisition sections are the default scene's.
#
# Geometry is in the rig frame (projector centre at the origin, x right, y down,
# z forward), in mm. Ground truth and every later artifact are in camera 1's frame.
name: seabed-survey

objects:
  # What an ROV sees looking ahead and down. Nothing in the processing was tuned to it
  # (docs/pipeline.md, "A scene not in the repository's tests").
  - name: seabed                    # textured sediment, tilted towards the rig
    type: plane
    center_mm: [0.0, 150.0, 1100.0]
    normal: [0.0, -0.6, -0.8]
    up: [0.0, 0.8, -0.6]
    size_mm: [900.0, 900.0]
    albedo: 0.15
    texture: {kind: checker, period_mm: 60.0, contrast: 0.5}
  - name: sphere                    # a polished buoy: strong specular highlights
    type: sphere
    center_mm: [-80.0, -20.0, 750.0]
    radius_mm: 60.0
    albedo: 0.6
    material: metal
    roughness: 0.2
    specular: 0.6
  - name: pipe                      # a dark pipe across the view, slightly inclined
    type: cylinder
    center_mm: [110.0, 0.0, 850.0]
    axis: [1.0, 0.2, 0.0]
    radius_mm: 25.0
    length_mm: 300.0
    albedo: 0.08
  - name: panel                     # a bright panel in open water, turned away
    type: box
    center_mm: [60.0, -120.0, 650.0]
    size_mm: [120.0, 60.0, 20.0]
    rotation_deg: [10.0, -30.0, 0.0]
    albedo: 0.8

water:
  method: kirk                      # b = k_b * NTU (Kirk); side_scatter: b from beta(90) per NTU
  k_b_per_ntu: 1.0                  # 1/m per NTU (uncertain by ~2x; research/optics.md §1)
  beta90_per_ntu: 0.0042            # 1/(m sr) per NTU, for method side_scatter
  absorption_water_per_m: 0.045     # pure water, green band
  particle_absorption_fraction: 0.03  # a_p = f_a * b (clay is a weak absorber)
  backscatter_fraction: 0.0183      # Fournier-Forand B = b_b / b (Petzold average particle)
  small_angle_cutoff_deg: 20.0      # forward-scatter kernels keep scattering inside this cone
  # b_per_m: 1.6                    # explicit coefficients override the NTU relation
  # a_per_m: 0.09
  extent_mm: 3000.0                 # open water ends here along every ray (tank wall, far field)
  refractive_index: 1.333
  salinity_psu: 0.0
  temperature_c: 20.0

acquisition:
  seed: 1                           # the same seed gives the same images
  ntu: [0.3, 1.4, 3.3, 6.0, 8.0]    # scans to render (override with simulate --ntu)
  exposure: 1.0                     # relative to the sensor's reference exposure
  supersample: 2                    # sub-pixel rays per axis for albedo and texture edges
  range_bins: 6                     # range bins of the forward-scatter kernels
  calibration:
    poses: 12                       # board poses every device sees whole (simulate --poses)
    corner_poses: 8                 # + poses one camera sees whole, near its image corners
                                    # (--corner-poses): there the distortion is decided
    distance_mm: [600.0, 1000.0]    # board centre distance from the rig
    max_tilt_deg: 35.0              # largest board tilt against the rig's axis
    ntu: 0.0                        # calibration in clear water (optionally turbid)
    max_board_fraction: 0.8
  marine_snow:
    density_per_m3: 0.0             # particles per m^3 (0: off; lab tank 10-1000; field up to 1e4)
    diameter_mm: [0.1, 2.0]         # power-law size range
    albedo: 0.6
