# Example job: a raster over the underside of a twisted, cambered blade.
#
# The blade (jobs/blade.stl, made by jobs/make_meshes.py) hangs 200 mm above the part origin.
# Its camber and twist keep turning the surface normal, and the ball-end tool must follow the
# normal to within 0.5 deg: 2 and 4 DoF cannot hold both tip and axis, so the planner
# escalates to 6 DoF.
#
# Plan it:   hrsa plan jobs/blade_raster.yaml -o out/
# Units: lengths in mm, angles in fields named *_deg. Unknown keys are errors.
version: 1
name: blade_raster

robot:
  lengths_mm: [100, 100, 100]        # arc length of sections 1, 2, 3
  joint_limits_deg:                  # the same range for every qd and every qb
    qd: [-90, 90]
    qb: [-90, 90]
  base:                              # the stage-4 base (frame 18) in part coordinates
    position_mm: [0, -40, -70]       # below the blade and to one side ...
    rpy_deg: [30, 0, 0]              # ... its z axis (the arm at rest) tilted 30 deg about x
  tool:
    type: ball                       # ball end: the tip target is the ball centre
    radius_mm: 3
    offset_mm: [0, 0, 0]             # tool tip in the end-effector frame
    axis: [0, 0, 1]                  # tool axis in the end-effector frame (along the arm)
  body_radius_mm: 6                  # one value for all three sections, or [r1, r2, r3]
  limits:                            # on each bending-vector component (for the time law)
    vel_deg_s: 30
    acc_deg_s2: 150
    jerk_deg_s3: 1500

part:
  mesh: blade.stl                    # relative to this file
  units: mm                          # or inch (x 25.4), or scale: <factor>

confinement:
  clearance_mm: 2                    # margin beyond the body radius
  tip_exempt_mm: 15                  # the last 15 mm of arm may touch where the tool cuts
  include_part: true                 # the blade itself is keep-out for the arm's body
  max_dof: 6

tolerances:
  position_mm: 0.01                  # tip position
  axis_deg: 0.5                      # tool axis against the planned axis
  path_mm: 0.05                      # allowed path deviation, for the time law

feed_mm_s: 5
safe_standoff_mm: 20                 # approach / retract distance from the surface

operations:
  - name: underside
    type: raster
    strategy: auto                   # try 2, then 4, then 6 DoF
    hold_deg: [0, 0, 0, 0, 0, 0]     # held sections (and the start of the 6-DoF solve)
    region:
      center_mm: [0, 0, 150]         # the grid's centre, below the blade
      size_mm: [64, 36]              # along the passes, across them
      ray_direction: [0, 0, 1]       # grid points are cast up onto the blade
    pattern_angle_deg: 0             # passes along part x (the span)
    stepover_mm: 6
    sample_interval_mm: 4
    axis:
      mode: normal                   # tool axis = -(surface normal), then lead, then tilt
      lead_deg: 0
      tilt_deg: 0
