# Three-link swimmer, paper Appendix B "Swimming" (model: gpsexp/tasks/assets/swimmer.xml).
# State x = (qpos, qvel), 10 dims: [rootx, rooty, rootz, head_joint, tail_joint, and their velocities];
# u = the two joint torques in N m (gear 1, clamped to +-150 by the model).
# 20 s at 20 Hz: T = 400, dt = 0.05 = 5 physics steps of 0.01 s.
name: swimmer
model: swimmer.xml
T: 400
dt: 0.05
cost:
  # 1/2 wu |u|^2 + 1/2 wv (v_x - v*)^2 with wu = 2e-5, wv = 1, v* = 2.0 m/s; v_x = qvel[0] = x[5].
  - {type: action, wu: 2.0e-5}
  - {type: state_target, index: 5, target: 2.0, weight: 1.0}
metric: {type: displacement, index: 0, name: distance_travelled, success: 1, stall_margin: 0.1}
conditions:
  - {qpos: [0.0, 0.0, 0.0, 0.0, 0.0], qvel: [0.0, 0.0, 0.0, 0.0, 0.0]}
test_conditions: []
# Initial controller: PD hold of the straight pose (kp in N m/rad, kd in N m s/rad) plus noise of
# variance var (N m)^2 per joint: joint angles wander by about 24 deg (std), it travels < 0.3 m.
init: {kp: 30.0, kd: 10.0, var: 400.0, u0: 0.0, gravity_comp: false}
point: {sites: [root]}  # drawn as the path in renders (no cost or metric uses it)
obs_indices: [2, 3, 4, 5, 6, 7, 8, 9]  # what a policy sees: heading, joint angles, all velocities (not the world x, y: a stationary policy must not depend on where it is)
render: {width: 480, height: 360, camera: track, path_width: 0.015}
# Actions the dynamics fit and the cost see: commanded (what the controller outputs, before
# MuJoCo's ctrlrange clamp) or applied (clamped); see gpsexp/sampling.py.
actions: applied   # measured: octopus GMM/5 < 0.05 after 120-155 samples (commanded: 200-225), peg3d on par
# algo=ilqg: the straight swimmer at rest is a saddle of the cost where plain iLQG never moves;
# perturb its initial nominal (measured: 3.30 m after 59 iterations with 1.0, 0 m with 0).
algo_defaults: {ilqg: {init_noise: 1.0}}
