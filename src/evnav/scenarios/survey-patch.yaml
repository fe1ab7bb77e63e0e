# A survey of a 1.0 m x 1.25 m patch of module A's hull beside the top line: azimuth 0.8-29 deg
# (y_T = 0.03-1.03 m), z_T = 2.58-3.82 m, between two circumferential handrails (z = 2.5, 3.9), with
# the first longitudinal handrail row (y = 0.105 m) along its edge, two circumferential seams with
# their bolts and a longitudinal seam (15 deg) across it. Boustrophedon strips along z_T at 0.6 m and
# 3 cm/s, 20 % overlap of the 98 mm swath, flown without yawing, then a fill-in pass along the handrail
# row rolled 14 deg to look under its bar (docs/survey.md sec. 6); the approach follows the handrail
# row from z = 1.3 m (the navigator settles on the rails before the featureless strips). The strips run
# on 150 mm past both ends of the region, so that the turns within the handrails' +-15 deg (y < 0.67 m) pass
# over them, whose edges fix the position along the axis where the thrusters' errors enter (docs/survey.md
# sec. 12). In the as-built surface (never in the shape model): a 150 x 50 mm missing panel 3 mm thick, a
# 12 mm protrusion 4 mm high and about 33 seeded impact craters of 2-50 mm, 0.15-0.2 of their diameter
# deep (0.3-10 mm). `evnav plan survey-patch` gives the time, path and predicted coverage in seconds.
name: survey-patch
description: survey of a 1 m x 1.25 m hull patch with ~35 defects (craters 2-50 mm, a missing panel, a protrusion)
seed: 1
duration_s: 1320
survey:
  region:
    box_min_T: [1.9, 0.03, 2.58]
    box_max_T: [2.3, 1.03, 3.82]
    normal_T: [0.97, 0.24, 0.0]
    cone_deg: 30
  start_T: [2.1, 0.075, 1.3]
  strip_overrun_mm: 150
damage:
  defects:
    - {kind: missing_panel, centre_T: [1.973, 0.718, 3.2], size_mm: 150, width_mm: 50, depth_mm: 3, axis_T: [0, 0, 1]}
    - {kind: protrusion, centre_T: [2.068, 0.365, 2.7], size_mm: 12, depth_mm: 4}
  populations:
    - kind: crater
      box_min_T: [1.9, 0.05, 2.6]
      box_max_T: [2.3, 1.01, 3.8]
      normal_T: [0.97, 0.24, 0.0]
      cone_deg: 20
      density_per_m2: 27
      d_min_mm: 2
      d_max_mm: 50
      exponent: 1.0
      depth_ratio: [0.15, 0.2]
      seed: 8
