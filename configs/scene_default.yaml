# turbid3d scene: the paper's test scene (§4): metal rods 0.7 m in front of the rig, a
# black surface behind them, open water beside it, plus a dark object that amplitude
# thresholding loses and a grey plane for depth precision.
#
# Geometry is in the rig frame (projector centre at the origin, x right, y down,
# z forward), in mm. Ground truth and every later artifact are in camera 1's frame.
name: rods-dark-backdrop

objects:
  - name: backdrop                  # matte black surface behind the rods; it covers the left
    type: plane                     # part of the view, so the right part is open water
    center_mm: [-150.0, 0.0, 1000.0]
    normal: [0.0, 0.0, -1.0]        # facing the rig
    up: [0.0, 1.0, 0.0]
    size_mm: [500.0, 700.0]         # width (along x), height (along up)
    albedo: 0.03
  - name: rod_left                  # three vertical metal rods, 20 mm diameter, 60 mm apart
    type: cylinder
    center_mm: [-60.0, 0.0, 700.0]
    axis: [0.0, 1.0, 0.0]
    radius_mm: 10.0
    length_mm: 600.0
    albedo: 0.45
    material: metal                 # Lambert + a Blinn-Phong specular lobe
    roughness: 0.3
    specular: 0.5
  - name: rod_centre
    type: cylinder
    center_mm: [0.0, 0.0, 700.0]
    axis: [0.0, 1.0, 0.0]
    radius_mm: 10.0
    length_mm: 600.0
    albedo: 0.45
    material: metal
    roughness: 0.3
    specular: 0.5
  - name: rod_right
    type: cylinder
    center_mm: [60.0, 0.0, 700.0]
    axis: [0.0, 1.0, 0.0]
    radius_mm: 10.0
    length_mm: 600.0
    albedo: 0.45
    material: metal
    roughness: 0.3
    specular: 0.5
  - name: dark_box                  # a dark object in open water: real, but weak
    type: box
    center_mm: [170.0, -40.0, 820.0]
    size_mm: [80.0, 80.0, 40.0]
    rotation_deg: [0.0, 20.0, 0.0]
    albedo: 0.04
  - name: grey_plane                # planar target for depth precision
    type: plane
    center_mm: [160.0, 120.0, 900.0]
    normal: [0.0, 0.0, -1.0]
    size_mm: [140.0, 90.0]
    albedo: 0.5
    texture: {kind: checker, period_mm: 30.0, contrast: 0.3}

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
