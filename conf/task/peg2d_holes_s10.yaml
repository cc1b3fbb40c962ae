# peg2d_holes with the holes at +-0.1 around the nominal slot (x = 0.8) instead of the paper's +-0.2:
# the hole-spread study (docs/experiments/hole_spread.md). Everything else is peg2d_holes'.
defaults:
  - peg2d_holes
  - _self_
name: peg2d_holes_s10
conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.7, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.766667, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.833333, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.9, 0, 0]}}
test_conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.725, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.775, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.825, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.875, 0, 0]}}
