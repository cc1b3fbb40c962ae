# @package _global_
# The public reference's blind-peg MDGPS (its experiment peg_blind_big): kl_step 2.0, the step
# multiplier in 0.01-1.0 shared by all conditions, the network trained with Adam for 4000 steps
# per policy step, a stationary network of the state (no clock); GMM prior, 5 samples per
# condition. (Its conditions start from one initial controller: ours do whenever they share the
# initial pose, as the hole tasks' conditions do.)
defaults:
  - override /algo: mdgps
  - override /prior: gmm
samples: 5
algo:
  kl_step: 2.0
  min_step_mult: 0.01
  max_step_mult: 1.0
  shared_step: true
  policy:
    optimizer: adam
    init_steps: 4000
    steps: 4000
    clock: 0
