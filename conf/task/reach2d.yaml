# A small planar 2-link arm reaching a point (not a paper task): fast, for tests and tutorials.
name: reach2d
model: reach2d.xml
T: 50
dt: 0.02
cost:
  - {type: action, wu: 1.0e-3}
  - {type: point_l12, wp: 1.0, alpha: 1.0e-5}
metric: {type: min_distance, name: target_distance, success: 0.01, stall_margin: 0.01}
point: {sites: [tip]}
target_site: target
conditions:
  - {qpos: [0.3, 0.4]}
test_conditions: []
init: {kp: 2.0, kd: 0.5, var: 0.5}
render: {camera: side, width: 320, height: 240}
# Actions the dynamics fit and the cost see: commanded (what the controller outputs, before
# MuJoCo's ctrlrange clamp) or applied (clamped); see gpsexp/sampling.py.
actions: applied   # measured: octopus GMM/5 < 0.05 after 120-155 samples (commanded: 200-225), peg3d on par
