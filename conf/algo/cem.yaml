# Cross-entropy method (Section 5.1, [21] Rubinstein & Kroese): the ceil(elite_fraction N) rollouts
# of lowest cost get weight 1, the rest 0, then the same weighted ML refit as algo=rwr (linear-
# Gaussian controllers, Figure 1, or with policy=nn the network of algo=gps, Figure 2).
defaults:
  - /policy@network: mlp  # the network of algo=gps, used with policy=nn
  - _self_
name: cem
_target_: gpsexp.algos.weighted.CEM
elite_fraction: 0.2     # in (0, 1]; the paper gives none; mbrl-lib's PETS uses 0.1, garage 0.05: 0.2 keeps
                        # 4 elites at 20 samples (the refit needs a few)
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
