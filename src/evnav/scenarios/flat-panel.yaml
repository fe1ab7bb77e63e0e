# A crossing of the large flat panel: the built-in station's 3 x 4 m radiator, 2.4 m below module A
# on a 10 cm strut. The strut is the only way there that keeps the 0.4-0.9 m standoff, so the path
# flies over the hull's handrail and seams at phi = 180 deg (leg 0), out along the top of the strut
# (1), up the panel's inner face toward its +y top corner (2), round the top edge (blend), across the
# outer face diagonally to the -y bottom corner at 7 cm/s (3: ~85 s with no edge in the laser patch,
# where the position in the panel's plane and the rotation about its normal run on the prediction),
# round the bottom edge, back along the inner face (4) and the underside of the strut (5), round the
# hull along a circumferential seam (6) and over the rails and circumferential handrails at
# phi = 242 deg (7); the run ends there, still flying (hovering, the laser line sees no along-track
# features). Near the corners the panel's side edges are in the swath, so both in-plane directions are
# fixed before and after the crossing. Where legs meet (hull/strut, strut/panel, strut/hull, the turn
# onto phi = 242 deg) the vehicle stops and pivots; the edges are wrapped by blends.
# Leg options: rays for the hull and inner-face legs start reach_m above the guide line (the panel
# overhangs them); the strut legs keep their guide on the 10 cm strut (smooth_m 0.02), 30 mm off its
# axis so that its -y edge is in the swath; the circumferential leg follows the hull 0.5 m past its
# ends (extend_m) so that its ends keep the hull's curvature.
name: flat-panel
description: hull features, out along the strut, round and across the 3 x 4 m radiator, back over features
seed: 1
duration_s: 1165
guidance:
  legs:
    - {start_T: [-2.099, -0.075, 7.0], end_T: [-2.099, -0.075, 4.55], up_T: [-1, 0, 0], reach_m: 1.2}
    - {start_T: [-2.699, -0.03, 4.05], end_T: [-3.875, -0.03, 4.05], up_T: [0, 0, 1], standoff_m: 0.5,
       smooth_m: 0.02, reach_m: 1.0}
    - {start_T: [-4.475, -0.03, 4.55], end_T: [-4.475, 1.47, 5.88], up_T: [1, 0, 0], reach_m: 1.0, smooth_m: 0.05}
    - {start_T: [-4.525, 1.47, 5.88], end_T: [-4.525, -1.47, 2.12], up_T: [-1, 0, 0], speed_mps: 0.07, smooth_m: 0.05}
    - {start_T: [-4.475, -1.47, 2.12], end_T: [-4.475, -0.03, 3.48], up_T: [1, 0, 0], reach_m: 1.0, smooth_m: 0.05}
    - {start_T: [-3.875, -0.03, 3.95], end_T: [-2.699, -0.03, 3.95], up_T: [0, 0, -1], standoff_m: 0.47,
       smooth_m: 0.02, reach_m: 1.0}
    - {start_T: [-2.245, 0.242, 3.52], end_T: [-0.829, -2.118, 3.52], up_T: [-0.857, -0.515, 0], reach_m: 1.0,
       extend_m: 0.5}
    - {start_T: [-0.988, -1.853, 3.52], end_T: [-0.988, -1.853, 0.6], up_T: [-0.470, -0.883, 0]}
