# @package _global_
# algo=gps as imitation of its controllers, for a task whose controllers are precise (the walker's
# stiff tracking law): the policy term's weight held small (lambda 1e-4, no dual step: the
# controllers keep optimizing their own cost), the reference's KL form (no state marginals
# under the fitted dynamics), the states of the 10 earlier iterations at every step, 4
# perturbed copies of every sample state labelled by the controllers' law (algo.perturb: the
# network learns the feedback gains), a 2x256 relu network trained with Adam on minibatches of
# 256; GMM prior, 5 samples per condition. docs/experiments/ilqg_walker.md measures it.
defaults:
  - override /algo: gps
  - override /prior: gmm
samples: 5
algo:
  lambda0: 1.0e-4
  alpha: 0.0
  policy_kl: reference
  augment_iterations: 10
  augment_stride: 1
  perturb: {copies: 4, scale: 1.0}
  policy:
    clock: 0   # stationary, as measured (algo.policy.clock=4 adds the clock)
    hidden: [256, 256]
    activation: relu
    optimizer: adam
    batch_size: 256
    init_steps: 10000
    steps: 3000
