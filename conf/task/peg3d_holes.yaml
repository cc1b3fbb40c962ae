# 3D peg insertion with an unknown hole position (paper Section 5.2, Figure 2): 4 train holes at
# distance 0.1 from the nominal hole (0.6, 0) along +-x and +-y, 4 test holes at distance 0.07 on
# the diagonals; same initial arm pose.
# Identical to peg3d.yaml except name and conditions (tests/test_task_peg.py checks this).
# Model: gpsexp/tasks/assets/peg3d.xml - 6-joint arm (shoulder pan z / lift y / roll x, elbow flex y,
# wrist roll x then flex y), upper arm and forearm 0.5, rigid 0.5-long peg (capsule r 0.02);
# square hole 0.044 wide (4 mm total clearance) and 0.15 deep in a table (top z = -0.40);
# gravity off (gravity-compensated arm, like the reference's PR2 model). dX = 12, dU = 6.
# Cost: 1/2 wu |u|^2 + wp l12(p_tip - p*), l12(z) = 1/2 |z|^2 + sqrt(alpha + |z|^2), alpha = 1e-5
# (the reference's value), p* = site "target" at the hole bottom (moves with body "hole").
name: peg3d_holes
model: peg3d.xml
T: 800
dt: 0.01          # 100 Hz: timestep 0.005 x frame_skip 2 (set in the MJCF)
cost:
  - {type: action, wu: 1.0e-6}
  - {type: point_l12, wp: 1.0, alpha: 1.0e-5}
metric: {type: min_distance, name: target_distance, success: 0.1, stall_margin: 0.02}
point: {sites: [tip]}
target_site: target
conditions:
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.7, 0, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.6, 0.1, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.5, 0, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.6, -0.1, 0]}}
test_conditions:
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.65, 0.05, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.55, 0.05, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.55, -0.05, 0]}}
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.65, -0.05, 0]}}
init:
  kp: 10.0        # N m / rad, PD hold of the initial pose
  kd: 3.0         # N m s / rad
  var: 0.5        # torque noise variance (N m)^2 per joint, before temporal smoothing
  u0: 0.0
  gravity_comp: false   # gravity is off in the model
obs_indices: null
render: {width: 480, height: 360, camera: oblique}
# Actions the dynamics fit and the cost see: commanded (what the controller outputs, before
# MuJoCo's ctrlrange clamp) or applied (clamped); see gpsexp/sampling.py.
actions: applied   # measured: octopus GMM/5 < 0.05 after 120-155 samples (commanded: 200-225), peg3d on par
