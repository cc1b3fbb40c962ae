# PILCO (Deisenroth & Rasmussen 2011), the model-based baseline of Figure 1: GP dynamics (SE-ARD,
# one GP per state dimension on x_{t+1} - x_t, marginal-likelihood hyperparameters), analytic
# moment matching over the horizon, L-BFGS on the expected saturating cost. The paper gave it
# 5 rollouts per iteration: samples=5 (the default). See gpsexp/algos/pilco.py.
name: pilco
_target_: gpsexp.algos.pilco.PILCO
gp_points: 100          # GP training set: this many transitions, uniformly at random without
                        # replacement from all transitions so far (redrawn every iteration). The
                        # moment matching costs O(n^2) per step: one iteration (policy_maxiter + 1
                        # evaluations) takes 12 / 12 / 32 CPU min on swimmer / peg2d / peg3d at 100,
                        # 39 / 24 / 81 at 200 (benchmarks/bench_pilco.py, 2026-12-22)
gp_maxiter: 100         # L-BFGS-B iterations of the marginal likelihood
policy_maxiter: 50      # L-BFGS-B iterations of the controller (each: one moment-matching rollout + gradient)
controller: time_varying  # time_varying (K_t, k_t: the class of Figure 1) or time_invariant (one K, k)
cost_width: 0.5         # sigma_c of the saturating cost, relative to the initial state's distance to the
                        # target (0.25 saturates: c(x0) = 1 - e^-8, no gradient; measured on peg2d)
joint_weight: 0.1       # point costs: joint-space term added to J*^T J* (relative to its mean eigenvalue)
ik_iterations: 200      # damped Gauss-Newton steps of the inverse kinematics that places the target q*
process_noise: true     # add the GP noise variances to the propagated state covariance
noise_sigma: 2.0        # exploration noise of the real rollouts: temporal smoothing in time steps (as algo=lqr)
noise_renormalize: true
checkpoint_steps: true  # recompute each step's graph in the backward pass (memory O(T) states)
# Refuse tasks with more state dimensions: the moment matching costs O(dX^2 n^2 (dX + dU)) time
# and O(dX^2 n^2) memory per time step. Octopus (dX = 50, dU = 19: 1275 output pairs), measured
# with n = 100 points on the shared 2-core machine: 10 s forward + 14 s backward and 1.3 GB of
# graph per time step, i.e. ~40 min and ~130 GB (without recomputation) per L-BFGS evaluation over
# T = 100: days per iteration. So algo=pilco refuses it (dX > max_state_dim); the paper did not
# run PILCO there either. Raise max_state_dim to try anyway.
max_state_dim: 20
