# Episodic REPS (Section 5.1, [17] Peters et al. 2010) on the time-varying linear-Gaussian
# controllers of Figure 1: rollout weights q_n ∝ exp(R_n / eta) under KL(q || p) <= epsilon,
# eta from the dual (float64, max-shift, analytic gradient, scipy L-BFGS-B), then a weighted ML
# refit of (K_t, k_t, C_t) per time step. The paper gives none of these values.
# The prior group is not used (only algo=reps_pseudo fits dynamics).
defaults:
  - /policy@network: mlp  # the network of algo=gps, used with policy=nn
  - _self_
name: reps
_target_: gpsexp.algos.reps.REPS
epsilon: 0.5            # KL bound per iteration (nats); MushroomRL's REPS example (lqr_bbo.py) uses 0.5
eta_min: 1.0e-8         # dual bounds on eta, in units of std(returns); the range cbfinn/gps uses for its LQR dual
eta_max: 1.0e16
policy: lingauss        # lingauss: linear-Gaussian controllers (Figure 1) | nn: the network (Figure 2;
                        # the paper could not get REPS to work on it, footnote 3)
noise_sigma: 0.0        # temporal smoothing of the exploration noise (steps; algo=lqr uses 2): white noise,
                        # since the per-step refit regresses u_t on x_t and smoothed noise is correlated with
                        # x_t (it drove the earlier steps): on the LQ test problem sigma 2 makes the refit read
                        # that correlation as feedback and the cost grows (test_smoothed_noise_misleads_the_per_step_regression)
noise_renormalize: true
ridge: 1.0e-6           # regression ridge on the change of K_t, relative to each state dim's weighted
                        # variance (ours: the update keeps the old gain where the samples carry no information)
cov_floor: 1.0e-8       # added to the refit action covariance (ours: keeps it positive definite)
gain_ess: 2.0           # refit the gains K_t only when the weights' ESS >= gain_ess * (dX + 1), else keep K_t
                        # and refit k_t, C_t (ours: with fewer samples the regression interpolates them and
                        # the covariance collapses to the floor in one iteration, e.g. CEM's 4 elites on peg2d)
dof_correction: true    # C_t / (1 - p / ESS), p the coefficients per action dim (ours: the usual residual
                        # degrees-of-freedom correction; false is the plain weighted ML covariance)
fit_iterations: 50      # policy=nn: LBFGS iterations of each weighted ML refit (ours; the first fit
                        # uses max(this, network.init_iterations))
min_std: 1.0e-4         # policy=nn: floor of the refit policy std (ours)
