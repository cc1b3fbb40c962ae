# Guided policy search under unknown dynamics (Algorithm 1, Section 4, Appendix A): one neural
# network policy (conf/policy, under algo.policy) trained from one linear-Gaussian controller per
# training condition; evaluated noise-free on the train and test conditions every iteration.
defaults:
  - /policy@policy: mlp
  - _self_
name: gps
_target_: gpsexp.algos.gps.GPS
# trajectory optimization of each controller (as algo=lqr, conf/algo/lqr.yaml)
kl_step: 0.2
min_step_mult: 1.0
max_step_mult: 10.0
init_eta: 1.0
noise_sigma: 2.0
noise_renormalize: true
regularization: 1.0e-6
eta_min: 1.0e-8
eta_max: 1.0e16
# the policy constraint (Section 4)
alpha: 0.01              # lambda_{i,t} += alpha * KL_t(pi || p_i) each iteration. The paper's "alpha = 10 works
                         # well" stalls the controllers on our costs (eta falls to its floor from the second
                         # iteration): +preset=gps_paper restores it. Measured: docs/experiments/gps_dual_rules.md
lambda0: 0.01            # initial lambda_{i,t} (not given in the paper; the reference's init_pol_wt is 0.01)
policy_kl: paper         # paper: KL(pi || p) as in Appendix A; reference: KL(p || pi) (the reference's C-step)
kl_inner_iterations: 30  # per-step fixed point between C_t and the mean (paper form)
kl_passes: 3             # backward/forward passes for the state marginals in the paper form's C-step
augment_iterations: auto # previous iterations whose states are relabelled by the current controllers and
                         # added to the policy's training set (Appendix A); auto: 3 with a prior or <= 10
                         # samples, else 0
augment_stride: 4        # the o-th earlier iteration's states enter at every augment_stride-th step (offset
                         # o % augment_stride), weighted augment_stride; 1: every step (the default until
                         # 2026-12-22; 4: the same policies on peg2d_holes, peg3d_holes and the swimmer at
                         # 0.4x the policy training, README "Appendix A's augmentation")
policy_prior: auto       # policy linearization prior: gmm (Appendix A) | none; auto: gmm when prior=gmm
policy_prior_iterations: 20  # EM iterations (warm-started) of the policy prior per refit: a rough prior suffices,
                             # and EM on all points of 20 trajectories dominated the iteration (benchmarks/bench_gps.py)
dual_update: paper       # paper: step 6 after the trajectory update, KL(pi || new p_i) (Algorithm 1's order);
                         # before_update: after step 4, the new policy against the controller it was fitted to
                         # (the violation left by the policy step; the reference's BADMM order), then step 5;
                         # excess: step 6 with only the KL beyond one trust-region step (epsilon / T);
                         # reference: the reference's BADMM rule
                         # (lg_step_schedule, doubling / halving by each step's KL, gpsexp/algos/dual.py)
relative_lambda: false   # true: lambda relative to the trust region (the C-step's policy term is
                         # eta lambda_t KL_t, weighed lambda_t in the backward pass at every eta)
inner_iterations: 1      # S-step / C-step passes per iteration on the same samples (the reference's 4);
                         # the dual step runs once, in the last
lg_step_schedule: [1.0e-4, 1.0e-3, 1.0e-2, 1.0e-2]  # dual_update=reference: its additive step, log-linear
                                                     # over schedule_iterations
schedule_iterations: ${iterations}
sample_on_policy: false  # algo=gps samples from its controllers (Algorithm 1); on-policy: algo=mdgps
