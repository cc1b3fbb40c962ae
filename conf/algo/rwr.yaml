# Reward-weighted regression (Section 5.1, [18] Peters & Schaal 2007, [11]): rollout weights
# exp(beta (R_n - max R) / std(R)) on the standardized returns (scale-free: the same beta on every
# task), then a weighted ML refit of the linear-Gaussian controllers (Figure 1) or, with
# policy=nn, of the neural network of algo=gps (Figure 2). The paper gives no temperature.
defaults:
  - /policy@network: mlp  # the network of algo=gps, used with policy=nn
  - _self_
name: rwr
_target_: gpsexp.algos.weighted.RWR
beta: 1.0               # temperature in standard deviations of the return (ours: a rollout one std
                        # below the best weighs e^-1 of it; for Gaussian returns the ESS is about N/e)
policy: lingauss        # lingauss: linear-Gaussian controllers (Figure 1) | nn: the network of algo=gps (Figure 2)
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
