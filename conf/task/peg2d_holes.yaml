# 2D peg insertion with an unknown hole position (paper Section 5.2, Figure 2): 4 train and 4 test
# slot positions within 0.2 of the nominal slot (x = 0.8) along the floor, same initial arm pose.
# Identical to peg2d.yaml except name and conditions (tests/test_task_peg.py checks this).
# Model: gpsexp/tasks/assets/peg2d.xml - planar arm, links 0.6 / 0.6, the third link is the
# 0.5-long peg (capsule r 0.02); slot 0.044 wide (4 mm total clearance), 0.15 deep, gravity off
# (gravity-compensated arm, like the reference's PR2 model).
# State = 3 joint angles + 3 velocities (dX = 6). The paper says "2 action dimensions", but 6 state
# dims from 3 hinges need 3 torques unless one joint is passive; we actuate all 3 (dU = 3).
# Cost: 1/2 wu |u|^2 + wp l12(p_tip - p*), l12(z) = 1/2 |z|^2 + sqrt(alpha + |z|^2), alpha = 1e-5
# (the reference's value), p* = site "target" at the slot bottom (moves with body "hole").
name: peg2d_holes
model: peg2d.xml
T: 800
dt: 0.01          # 100 Hz: timestep 0.005 x frame_skip 2 (set in the MJCF)
cost:
  - {type: action, wu: 1.0e-6}
  - {type: point_l12, wp: 1.0, alpha: 1.0e-5}
metric: {type: min_distance, name: target_distance, success: 0.1, stall_margin: 0.02}
point: {sites: [tip]}
target_site: target
conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.6, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.7333333333, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.8666666667, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [1, 0, 0]}}
test_conditions:
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.65, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.75, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.85, 0, 0]}}
  - {qpos: [-1.5, 1.1, 1.2], body_pos: {hole: [0.95, 0, 0]}}
init:
  kp: 10.0        # N m / rad, PD hold of the initial pose
  kd: 3.0         # N m s / rad
  var: 0.5        # torque noise variance (N m)^2 per joint, before temporal smoothing
  u0: 0.0
  gravity_comp: false   # gravity is off in the model
obs_indices: null
render: {width: 480, height: 360, camera: side}
# Actions the dynamics fit and the cost see: commanded (what the controller outputs, before
# MuJoCo's ctrlrange clamp) or applied (clamped); see gpsexp/sampling.py.
actions: applied   # measured: octopus GMM/5 < 0.05 after 120-155 samples (commanded: 200-225), peg3d on par
