# A survey of a band of the ISS Node 2 "Harmony" mesh shipped with evnav (ISS Mimic, MIT licence):
# the top of the hull (outward normals within 35 deg of +x_T) between z_T = 1.4 and 2.6 m (clear hull: a port opens the top from 3.6 m), about
# 0.8 m around, in strips along z_T at 0.6 m and 3 cm/s with 20 % overlap. The mesh is the shape
# model and (with the as-built deviation) the surface flown; no damage. `evnav plan survey-node2`
# predicts the coverage that the flight's inspection product measures.
name: survey-node2
description: survey of a 0.8 m x 1.2 m band of the ISS Node 2 mesh's top at 0.6 m (11 strips, 888 s)
seed: 1
duration_s: 900
target:
  file: ../data/iss/node2_harmony.stl
  units: mm
  scale: 100
survey:
  region:
    box_min_T: [1.0, -0.4, 1.4]
    box_max_T: [2.6, 0.4, 2.6]
    normal_T: [1.0, 0.0, 0.0]
    cone_deg: 35
