# Figure 2: RWR on the neural-network policy of algo=gps (= algo=rwr algo.policy=nn, under its own
# name so that MLflow's algo tag, and the report's curves, tell it apart from the Figure 1 rwr).
defaults:
  - rwr
  - _self_
name: rwr_nn
policy: nn
