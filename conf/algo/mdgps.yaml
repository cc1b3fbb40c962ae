# Mirror descent guided policy search (Montgomery & Levine 2016; the reference's ALG_MDGPS), beyond
# the paper: the same network policy, samples and evaluation as algo=gps, but each controller's KL
# step is anchored at the policy's linearization, KL(p_i || pibar_i) <= epsilon_i, and the policy is
# then fitted to the new controllers; no dual variables (gpsexp.algos.gps.MDGPS).
defaults:
  - /policy@policy: mlp
  - _self_
name: mdgps
_target_: gpsexp.algos.gps.MDGPS
# the KL step (as algo=lqr, conf/algo/lqr.yaml), anchored at the policy linearization
kl_step: 1.0              # the reference's MDGPS example (mjc_mdgps_example: kl_step 1.0, min 0.5, max 3.0)
min_step_mult: 0.5
max_step_mult: 3.0
init_eta: 1.0
noise_sigma: 2.0
noise_renormalize: true
regularization: 1.0e-6
eta_min: 1.0e-8
eta_max: 1.0e16
augment_iterations: auto # as algo=gps: previous iterations' states relabelled by the current controllers
augment_stride: 4        # the o-th earlier iteration's states enter at every augment_stride-th step (offset
                         # o % augment_stride), weighted augment_stride; 1: every step (as algo=gps)
policy_prior: auto       # policy linearization prior: gmm | none; auto: gmm when prior=gmm
policy_prior_iterations: 20  # EM iterations (warm-started) of the policy prior per refit: a rough prior suffices,
                             # and EM on all points of 20 trajectories dominated the iteration (benchmarks/bench_gps.py)
sample_on_policy: false  # true: on-policy MDGPS (the reference's variant): from the second iteration the policy,
                         # with its own (smoothed) noise, collects the N rollouts of each condition; the
                         # dynamics are fitted on them, the C-step is anchored at the policy's linearization
                         # around them, and the S-step trains on the policy's states
