# peg2d_holes with the holes at +-0.012 around the nominal slot (x = 0.8) instead of the paper's +-0.2:
# the hole-spread study (docs/experiments/hole_spread.md). Everything else is peg2d_holes'.
defaults:
  - peg2d_holes
  - _self_
name: peg2d_holes_s012
conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.788, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.796, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.804, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.812, 0, 0]}}
test_conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.791, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.797, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.803, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.809, 0, 0]}}
