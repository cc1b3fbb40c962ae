# 3D peg insertion (paper Appendix B; Figure 1, trajectory optimization).
# Model: gpsexp/tasks/assets/peg3d.xml - 6-joint arm (shoulder pan z / lift y / roll x, elbow flex y,
# wrist roll x then flex y), upper arm and forearm 0.5, rigid 0.5-long peg (capsule r 0.02);
# square hole 0.044 wide (4 mm total clearance) and 0.15 deep in a table (top z = -0.40);
# gravity off (gravity-compensated arm, like the reference's PR2 model). dX = 12, dU = 6.
# Cost: 1/2 wu |u|^2 + wp l12(p_tip - p*), l12(z) = 1/2 |z|^2 + sqrt(alpha + |z|^2), alpha = 1e-5
# (the reference's value), p* = site "target" at the hole bottom (moves with body "hole").
name: peg3d
model: peg3d.xml
T: 800
dt: 0.01          # 100 Hz: timestep 0.005 x frame_skip 2 (set in the MJCF)
cost:
  - {type: action, wu: 1.0e-6}
  - {type: point_l12, wp: 1.0, alpha: 1.0e-5}
metric: {type: min_distance, name: target_distance, success: 0.1, stall_margin: 0.02}
point: {sites: [tip]}
target_site: target
# Initial pose: arm raised and turned to +y, peg tilted ~20 deg from vertical, tip ~0.15 above the
# table and ~0.8 from the hole bottom.
conditions:
  - {qpos: [0.7, -0.9, 0.4, 1.3, -0.4, 0.9], body_pos: {hole: [0.6, 0.0, 0.0]}}
test_conditions: []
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
# The GMM prior's EM on every 4th time step of the buffered trajectories (prior.stride=1: every
# step, the paper's). Measured (README, speed section): the same one-step prediction error
# (0.2179 against 0.2173) and learning curve (3 seeds, 60 iterations: final 0.0006 / 0.0003 /
# 0.0004 against 0.0004 / 0.0595 / 0.0001) at 0.6x the iteration time.
prior_defaults: {gmm: {stride: 4}}
