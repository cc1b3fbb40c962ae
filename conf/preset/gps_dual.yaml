# @package _global_
# algo=gps with the dual step of Algorithm 1 driving the policy term (lambda_0 = 0.01, alpha = 0.01, the
# paper's KL form of Appendix A) and the paper's network class (40 softplus units, LBFGS, the earlier
# iterations' states of Appendix A at every 4th step, no perturbed states), with the clock as input.
# The paper's presets (gps_paper, gps_gmm5, gps_none, gps_none20) and the mechanisms' (gps_badmm,
# gps_dart, gps_dagger, gps_fixed_lambda) start from it. docs/experiments/gps_dual_rules.md measures it.
# Use: gpsexp task=peg2d +preset=gps_dual prior=gmm samples=5
defaults:
  - override /algo: gps
algo:
  alpha: 0.01
  lambda0: 0.01
  policy_kl: paper
  augment_iterations: auto
  augment_stride: 4
  perturb: {copies: 0}
  policy:
    clock: 4
    hidden: [40]
    activation: softplus
    optimizer: lbfgs
    batch_size: null
    init_steps: 4000
    steps: 2000
