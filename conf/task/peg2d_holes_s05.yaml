# peg2d_holes with the holes at +-0.05 around the nominal slot (x = 0.8) instead of the paper's +-0.2:
# the hole-spread study (docs/experiments/hole_spread.md). Everything else is peg2d_holes'.
defaults:
  - peg2d_holes
  - _self_
name: peg2d_holes_s05
conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.75, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.783333, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.816667, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.85, 0, 0]}}
test_conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.7625, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.7875, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.8125, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.8375, 0, 0]}}
