# Example job: the paper's Fig. 8, a 30 mm straight line of the end effector at 6 DoF.
#
# The paper moves the tip 30 mm along a straight line, holding the orientation, with the
# inverse-Jacobian IK (Sec. 3.4.3), and reports a maximum vertical error under 30 um. Here the
# line starts at the tip pose of q = (20, 30, -40, 25, 60, 35) deg and runs 30 mm back along the
# stage-4 base's x axis, with the tool axis fixed. No part: the line runs in free space, so the
# operation is a `path` (an explicit polyline, resampled) with a fixed axis and no projection.
# The planner holds the tool axis; the roll about it is free (a tool is symmetric about its
# axis), which is one constraint fewer than the paper's full orientation.
# 2 and 4 DoF cannot hold a fixed axis along a line; 6 DoF meets 1 um and 0.001 deg.
#
# Plan it:   hrsa plan jobs/fig8_line.yaml -o out/
version: 1
name: fig8_line

robot:
  lengths_mm: [100, 100, 100]        # the paper's three 100 mm sections
  base:
    position_mm: [0, 0, 0]           # part coordinates = stage-4 base frame
    rpy_deg: [0, 0, 0]
  tool:
    type: flat                       # no tool offset: the tip is the end-effector origin
  body_radius_mm: 6

# No part section: nothing to project on, nothing to keep out.

tolerances:
  position_mm: 0.001                 # 1 um, well inside the paper's 30 um
  axis_deg: 0.001

operations:
  - name: line_30mm
    type: path
    strategy: auto                   # the planner shows that 2 and 4 DoF do not serve
    hold_deg: [20, 30, -40, 25, 60, 35]   # the start pose (the 6-DoF solve starts here)
    points_mm:                       # start and end of the line: 30 mm along -x
      - [165.8399, 23.8075, 228.2040]
      - [135.8399, 23.8075, 228.2040]
    sample_interval_mm: 1            # 31 points
    project: false                   # free space: no surface under the line
    approach: false                  # the line is the whole motion
    axis:
      mode: fixed                    # the tool axis of the start pose, held along the line
      direction: [0.8500, 0.3741, 0.3708]
