# @package _global_
# On-policy MDGPS (the reference's variant): from the second iteration the policy, with its own
# noise, collects each condition's rollouts; GMM prior, 5 samples per condition.
defaults:
  - override /algo: mdgps
  - override /prior: gmm
samples: 5
algo:
  sample_on_policy: true
