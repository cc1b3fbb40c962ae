# Planar bipedal walker, paper Appendix B "Walking" (model: gpsexp/tasks/assets/walker.xml, a copy of
# dm_control's suite walker, Apache 2.0; the changes are listed in the file).
# Torso and two three-link legs: 9 DoF (rootz, rootx, rooty = pitch, then right hip/knee/ankle,
# left hip/knee/ankle), state x = (qpos, qvel), 18 dims; u = 6 motor commands in [-1, 1]
# (gears 100 / 50 / 20 N m). Torso height p_z = 1.3 + x[0]; forward velocity v_x = x[10].
# 5 s at 100 Hz: T = 500, dt = 0.01 = 4 physics steps of 0.0025 s.
name: walker
model: walker.xml
T: 500
dt: 0.01
cost:
  # 1/2 wu |u|^2 + 1/2 wv (v_x - 2.1)^2 + 1/2 wh (p_z - p_z*)^2, wu = 1e-4, wv = wh = 1.
  # p_z* = 1.3 m, the standing torso height of this model (it stands at 1.2998 m on its straight
  # legs, 0.2 mm of contact penetration): x[0] = p_z - 1.3, so the target is x[0] = 0. (The paper's
  # 1.1 m is for its own model.)
  - {type: action, wu: 1.0e-4}
  - {type: state_target, index: 10, target: 2.1, weight: 1.0}
  - {type: state_target, index: 0, target: 0.0, weight: 1.0}
# distance travelled (rootx displacement) by rollouts that did not fall; a fallen rollout counts
# fallen_value (0 m) in the per-sample metric, and task.metric_extras gives the fall fraction and
# the mean distance of the upright rollouts alone. Fall: torso below min_height or |pitch| > max_tilt
# at any step.
metric:
  type: upright_displacement
  index: 1
  name: distance_travelled
  success: 3.0       # walks 3 m (of the demonstration's 4.86) in the 5 s
  stall_margin: 0.2
  fall: {height_index: 0, height_offset: 1.3, min_height: 0.9, tilt_index: 2, max_tilt: 1.0, fallen_value: 0.0}
conditions:
  - {qpos: [0, 0, 0, 0, 0, 0, 0, 0, 0], qvel: [0, 0, 0, 0, 0, 0, 0, 0, 0]}
test_conditions: []
# Initial controller: the demonstration (gpsexp/data/walker_demo.npz, made by `gpsexp-demo task=walker`
# with the settings below): a time-varying LQR tracking controller around the demonstrated gait
# (u_t = U_t + K_t (x_t - X_t)) and its covariance 1e-3 I, the noise algo=lqr / gps / mdgps sample
# with; add `var: v` to replace the covariance by v * I. Its noise-free rollout is the gait (4.86 m
# in 5 s, upright). Falls of its noisy rollouts (smoothed noise of sigma 2 steps; the file's
# info.robustness has 20 at seed 0: none fall at 1e-5, 1e-4 or 1e-3): at var 1e-3, 1 of 200
# (seeds 11 and 12, 100 each); at 3e-3, 10 of 200. tests/test_demo.py counts them.
init: {from: walker_demo.npz}
# The paper's samples per iteration without a prior for this task (Figure 2's walker: 40, where the
# other tasks take 20), read by conf/preset/gps_none.yaml and mdgps_none.yaml. With 20 samples the
# per-step dynamics fit of the 18 + 6 dimensional walker, without a prior, is underdetermined and its
# forward marginals diverge (state variances of 1e56 by step 499): GPS and MDGPS fail every seed.
samples_defaults: {none: 40}
# gpsexp-demo task=walker (gpsexp/demo.py): (1) receding-horizon iLQG on the true model makes the
# gait. The planner's cost is the task's with these edits (plan.<path> in this config): control
# weight 0.1 (not 1e-4: with 1e-4 the plans bang the actuators and fall), target speed 1.0 m/s
# (not 2.1), height weight 10, plus 1/2 w_pitch pitch^2. The saved demonstration and its reported
# cost use the task's cost. (2) track: 1 replaces the planner's short-horizon gains by full-horizon
# TVLQR tracking gains around the gait: dynamics linearized along it with finite-difference step
# lin_eps (1e-2 - 3e-2: secant Jacobians across contact onsets; 1e-6 gives |A| ~ 1e5 there and gains
# up to 1e4), cost 1/2 dx^T Q dx + 1/2 r |du|^2, Q = diag(q_pos joint angles, q_height, q_pitch, q_x
# forward position, q_vel velocities). The fall count is a narrow function of these weights (hand-set
# ones, lin_eps 1e-2, q_pos 0.1, q_pitch 10, r 1: 4 of 20 fall at var 1e-5, 1e-4 and 1e-3 alike), so
# they are searched: tune=N (gpsexp/demo.py tune_tracking) tries N random settings on the fall count
# of tune_n rollouts at var, on other noise than the robustness check's.
# `gpsexp-demo task=walker nominal=walker_demo.npz` restabilizes the saved gait without planning.
demo:
  horizon: 35          # planning horizon, control steps (0.35 s)
  replan: 2            # replan every 2 control steps
  iters: 2             # iLQG iterations per replan (init_iters at the first)
  init_iters: 10
  w_pitch: 3.0
  pitch_index: 2
  plan_substeps: 1     # the planner simulates 1 physics step of 0.01 s per control step (the plant: 4 of 0.0025)
  var: 1.0e-3          # covariance var * I of the saved controller
  plan: {cost.0.wu: 0.1, cost.1.target: 1.0, cost.2.weight: 10.0}
  init: {kp: 100.0, kd: 10.0, var: 0.01, u0: 0.0, gravity_comp: true}   # where the planner starts: PD hold of the standing pose
  track: 1             # ship the TVLQR tracking controller (0: the planner's executed feedback)
  # the tracking weights below were found by `gpsexp-demo task=walker nominal=walker_demo.npz tune=100`
  # (100 random settings, each scored by the falls of 60 rollouts at var 1e-3, noise seed 1: 0 of 60)
  lin_eps: 3.0e-2
  q_pos: 7.806
  q_vel: 0.01646
  q_height: 0.0
  q_pitch: 0.6776
  q_x: 0.1658
  r: 0.2849
  height_index: 0
  x_index: 1
  check_n: 20          # noisy rollouts per covariance for info.robustness (seed check_seed)
  check_seed: 0
point: {sites: [torso_site]}   # drawn as the path in renders (no cost or metric uses it)
obs_indices: [0, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17]  # a policy sees all but the world x
render: {width: 480, height: 360, camera: side, path_width: 0.01}
actions: applied
