# Example job: waterline contours on the underside of a dome, where a tilt tolerance lets
# 4 DoF serve.
#
# The dome (jobs/dome.stl: a sphere of 80 mm radius centred 350 mm above the part origin) is
# overhead. Each waterline is a circle around the arm's axis. With section 1 held straight,
# sections 2-3 (4 DoF) put the ball centre exactly on the path but cannot hold the tool
# exactly along the surface normal as well: the axis leans off it by up to a few degrees. The
# process allows that (axis_deg below), so the planner takes 4 DoF, the stiffer choice, and
# does not need section 1.
#
# Plan it:   hrsa plan jobs/dome_contour.yaml -o out/
version: 1
name: dome_contour

robot:
  lengths_mm: [100, 100, 100]
  base:
    position_mm: [0, 0, 0]           # the stage-4 base under the dome's centre
    rpy_deg: [0, 0, 0]
  tool:
    type: ball
    radius_mm: 2
  body_radius_mm: 6

part:
  mesh: dome.stl
  units: mm

confinement:
  clearance_mm: 1
  tip_exempt_mm: 15
  include_part: true

tolerances:
  position_mm: 0.01
  axis_deg: 0.5                      # job-wide; the contour below relaxes it
  path_mm: 0.2                       # the dome's 10 mm facets leave the ball up to 0.08 mm
                                     # closer than its radius between waterline points

operations:
  - name: waterlines
    type: contour
    strategy: auto                   # 2 DoF cannot reach the circles; 4 can, within the tilt
    hold_deg: [0, 0, 0, 0, 0, 0]     # section 1 straight
    plane_normal: [0, 0, 1]          # horizontal planes ...
    heights_mm: [284, 285.5]         # ... at these heights above the part origin
    standoff_mm: 6                   # approach/retract standoff, closer than the default
    sample_interval_mm: 2.5              # chords within path_mm of the 46 mm circles (sagitta 0.017 mm)
    direction: ccw                   # about plane_normal, seen from above
    tolerances:
      axis_deg: 15                   # the tilt this finishing pass tolerates
    axis:
      mode: normal
