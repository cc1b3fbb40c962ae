# iLQG on the true MuJoCo model (Tassa, Erez & Todorov 2012): Figure 1's "iLQG, true model" line.
# No rollouts are sampled (samples = 0 per iteration); the prior group is ignored (the model is known).
# Dynamics derivatives: task.linearize (mjd_transitionFD, centered, chained over the substeps).
name: ilqg
_target_: gpsexp.algos.ilqg.ILQG
mu_init: 1.0             # Levenberg-Marquardt regularization (Tassa's lambda), initial value
mu_factor: 1.6           # geometric factor of the mu schedule (up on non-PD Quu / failed line search)
mu_min: 1.0e-6           # below it mu = 0
mu_max: 1.0e10           # above it iLQG stops
regularization: control  # control: Quu + mu I; state: Vxx + mu I (Tassa et al. 2012)
line_search_steps: 11    # backtracking on the feed-forward term: alpha = 10^linspace(0, log10(alpha_min), steps)
alpha_min: 1.0e-3
z_min: 0.0               # accept alpha if actual / expected improvement > z_min
tol: 1.0e-7              # stop on relative improvement below tol
tol_grad: 1.0e-4         # stop when the feed-forward step max |k_t| / (|u_t| + 1), averaged over t, is below it
max_retries: 20          # backward pass + line search attempts per iteration (mu rising)
output_var: 1.0e-4       # covariance output_var * I of the output controller (the artifact)
clip_actions: true       # forward passes clip u to the actuator ranges (the nominal stays feasible)
# std of a smoothed random perturbation of the initial feed-forward (seeded); a task may set its own
# default (task.algo_defaults.ilqg.init_noise: the swimmer's 1.0 leaves the straight-at-rest saddle)
init_noise: ${oc.select:task.algo_defaults.ilqg.init_noise,0.0}
