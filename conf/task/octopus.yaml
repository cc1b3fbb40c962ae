# Octopus arm (paper Appendix B, Section 5.1): six four-sided chambers in the plane, the midpoint
# of the first edge fixed; 25 DoF (12 free vertices x 2 slides + the base-edge hinge), dX = 50.
# Model: gpsexp/tasks/octopus.py (tendon network; every vertex body is a child of the world, so
# the tip is linear in qpos and the Gauss-Newton Hessian of the point cost is exact).
# dU = 19: 12 longitudinal + 6 transverse edge muscles (activation in [0, 1], contraction only,
# no activation state) + 1 base-rotation motor in [-1, 1] (the first edge is rigid).
# Physics timestep 0.005 s (implicitfast; stiffer tendon limits than at 0.01 s), control period
# dt = 0.05 s (frame_skip 10, 20 Hz), T = 100 steps = 5 s; the arm settles within ~1 s.
# Target (1.2, 1.2): 1.70 from the fixed point, less than the length of the fully contracted
# straight arm (1.8), so the arm must curl (~100 degrees; base rotation and contraction alone do
# not reach it); the rest tip (3, 0) is 2.16 away. Constant activations found by random search
# reach it within 0.004. Cost: 1/2 wu |u|^2 + wp l12(tip - target), wu = 1e-3, wp = 1.
name: octopus
model:
  _target_: gpsexp.tasks.octopus.build_mjcf
  target: [1.2, 1.2]
T: 100
dt: 0.05
cost:
  - {type: action, wu: 1.0e-3}
  - {type: point_l12, wp: 1.0, alpha: 1.0e-5}
# The GMM prior's EM stops at a relative change of 1e-3 of its per-point objective (prior.tol=1e-4:
# the default of the other tasks). Measured (docs/speed.md, the GMM prior): the same held-out
# one-step error (0.2012 against 0.2019, 3 seeds x 8 iterations) and learning curve (GMM + 5, 3
# seeds, 40 iterations: mean 0.0500 / 0.0282 at iterations 25 / 40 against 0.0498 / 0.0258) with
# 2-4 EM iterations instead of 5-14 per update, 2.4x less EM time.
prior_defaults: {gmm: {tol: 1.0e-3}}
metric: {type: final_distance, name: target_distance, success: 0.1, stall_margin: 0.2}  # the paper's alpha = 10 creeps 0.12 per 10 iterations
point: {sites: [p6a, p6b]}
target_site: target
conditions:
  - {site_pos: {target: [1.2, 1.2, 0.0]}}
test_conditions: []
# Muscle tonus 0.3 (base motor 0); std sqrt(var) = 0.14, so the clamp at activation 0 (MuJoCo
# ctrlrange) binds for ~2% of the samples; the tip then wanders by ~0.05 (std) around its mean.
init:
  kp: 0.0
  kd: 0.0
  var: 0.02
  u0: [0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.0]
render: {width: 480, height: 360, camera: top, path_width: 0.015}  # 0.004 (default) is < 1 px from 4 m
# Actions the dynamics fit and the cost see: commanded (what the controller outputs, before
# MuJoCo's ctrlrange clamp) or applied (clamped); see gpsexp/sampling.py.
actions: applied   # measured: octopus GMM/5 < 0.05 after 120-155 samples (commanded: 200-225), peg3d on par
