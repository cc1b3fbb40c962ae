# Trajectory optimization under unknown dynamics (Section 3): "ours" in Figure 1.
name: lqr
_target_: gpsexp.algos.lqr.LQR
kl_step: 0.2           # epsilon per time step; the KL bound is kl_step * step_mult * T
min_step_mult: 1.0     # floor of step_mult (the reference uses 0.01). With noisy local fits the
                       # predicted improvement is biased upwards (the LQR exploits fit noise), so
                       # predicted >> actual even while the true cost falls, the rule keeps halving
                       # the step, and 0.01 freezes the swimmer (epsilon 0.8 nats over 400 steps).
max_step_mult: 10.0
init_eta: 1.0
noise_sigma: 2.0       # temporal smoothing of the exploration noise, in time steps
noise_renormalize: true
regularization: 1.0e-6 # added to the [x, u] block of the dynamics fit
eta_min: 1.0e-8
eta_max: 1.0e16
