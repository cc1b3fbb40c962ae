# peg3d_holes with the holes at +-0.05 around the nominal slot instead of the paper's +-0.1: the
# hole-spread study (docs/experiments/hole_spread.md). Everything else is peg3d_holes'.
defaults:
  - peg3d_holes
  - _self_
name: peg3d_holes_s05
conditions:
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.65, 0, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.6, 0.05, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.55, 0, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.6, -0.05, 0]}}
test_conditions:
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.625, 0.025, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.575, 0.025, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.575, -0.025, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.625, -0.025, 0]}}
