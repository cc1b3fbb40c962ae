# @package _global_
# algo=gps with the reference's BADMM-like dual: the step rising 1e-4 -> 1e-2 over the iterations
# with each step's weight doubled or halved by its KL (dual_update=reference), the entropy penalty
# rising 1e-3 -> 1e-1, 4 inner S-step / C-step passes; GMM prior, 5 samples per condition.
defaults:
  - gps_dual
  - override /algo: gps
  - override /prior: gmm
samples: 5
algo:
  dual_update: reference
  ent_reg_schedule: [1.0e-3, 1.0e-1]
  inner_iterations: 4
  policy: {clock: 0}   # stationary, as measured (algo.policy.clock=4 adds the clock)
