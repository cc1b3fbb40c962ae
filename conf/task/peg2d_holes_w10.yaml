# peg2d_holes with a slot 10 mm wider than the peg (gap 0.054, the public reference's 3D slot's
# clearance) instead of 4 mm: the floor boxes moved 5 mm apart per condition (geom_pos).
# A diagnostic of the hole-spread study (docs/experiments/hole_spread.md); everything else is
# peg2d_holes'.
defaults:
  - peg2d_holes
  - _self_
name: peg2d_holes_w10
conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.6, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.7333333333, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.8666666667, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [1.0, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
test_conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.65, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.75, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.85, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.95, 0, 0]}, geom_pos: {floor_left: [-0.766, 0, -0.425], floor_right: [0.766, 0, -0.425]}}
