# "REPS (20 + 500)" (Section 5.1, after [16] Lioutikov et al. 2014): REPS (conf/algo/reps.yaml)
# on the real rollouts plus pseudo-rollouts of the controller through time-varying linear-Gaussian
# dynamics fitted to them with dynamics.fit and the configured prior (prior=gmm|none|window, as
# algo=lqr). Pseudo-rollouts never count as samples. Run with samples=20 for the paper's "20 + 500".
name: reps_pseudo
_target_: gpsexp.algos.reps.REPSPseudo
epsilon: 0.5            # as algo=reps
eta_min: 1.0e-8
eta_max: 1.0e16
pseudo_samples: 500     # the paper's 500 pseudo-samples per iteration
regularization: 1.0e-6  # added to the [x, u] block of the dynamics fit, as algo=lqr
policy: lingauss        # only lingauss: the pseudo-rollouts run linear-Gaussian controllers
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
