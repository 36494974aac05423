# Example job: camera inspection of the wall of a narrow bore.
#
# The arm enters a 40 mm bore (jobs/bore.stl: a tube, 20 mm inner radius, 400 mm long, from the
# part origin up). Sections 1 and 2 sit straight inside the bore; there is no room for them to
# bend, so the confinement caps the strategy at 2 DoF: only section 3 moves, and it aims the
# camera at eight spots on the wall ahead, from 20 to 60 mm away.
#
# Plan it:   hrsa plan jobs/bore_inspect.yaml -o out/
version: 1
name: bore_inspect

robot:
  lengths_mm: [100, 100, 100]
  base:
    position_mm: [0, 0, 0]           # the stage-4 base sits on the bore axis, at its mouth
    rpy_deg: [0, 0, 0]               # the arm at rest points up the bore
  tool:
    type: camera                     # its z axis is the line of sight
    offset_mm: [0, 0, 0]
    axis: [0, 0, 1]
  body_radius_mm: 6

part:
  mesh: bore.stl
  units: mm

confinement:
  clearance_mm: 2
  tip_exempt_mm: 0                   # a camera never touches: the whole arm must stay clear
  include_part: true                 # the tube's wall (a mesh) ...
  max_dof: 2                         # ... leaves sections 1-2 no room: only section 3 moves
  keep_out:
    - type: bore                     # the same bore as an exact primitive: free inside r = 20
      p0_mm: [0, 0, 0]
      p1_mm: [0, 0, 400]
      radius_mm: 20

tolerances:
  position_mm: 0.01
  axis_deg: 0.2                      # for inspect: the aim angle (tool axis to the target)

operations:
  - name: wall_ring
    type: inspect
    strategy: auto                   # capped at 2 by the confinement
    hold_deg: [0, 0, 0, 0, 0, 0]     # sections 1-2 straight
    targets_mm:                      # spots on the wall, snapped onto the mesh (project)
      - [20.0, 0.0, 340]
      - [14.1421, 14.1421, 335]
      - [0.0, 20.0, 340]
      - [-14.1421, 14.1421, 345]
      - [-20.0, 0.0, 340]
      - [-14.1421, -14.1421, 335]
      - [0.0, -20.0, 340]
      - [14.1421, -14.1421, 345]
    project: true
    standoff_range_mm: [20, 60]      # the camera's focus range along its axis
    dwell_s: 0.5                     # exposure time at each station
    axis:
      mode: normal                   # nominal line of sight: into the wall
