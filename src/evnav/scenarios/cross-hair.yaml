# The default mission flown with a cross-hair rig: a second laser line through the same laser end,
# turned 90 deg about the look axis (along the track), triangulated by a second camera of the same
# optics (docs/sensor.md, "A second line"; issue 13 sec. 3). A scan keeps a line's worth of points for
# each line (500; 250 shared let Node 2's ends down, docs/results.md sec. 11.10). The paper's
# single-line rig is laser.lines: 1.
name: cross-hair
description: default mission with a cross-hair laser rig (two lines, two cameras, 500 scan points)
seed: 1
duration_s: 600
laser:
  lines: 2
nav:
  max_scan_points: 500
