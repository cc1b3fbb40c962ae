# Figure 2: CEM on the neural-network policy of algo=gps (= algo=cem algo.policy=nn, under its own
# name so that MLflow's algo tag, and the report's curves, tell it apart from the Figure 1 cem).
defaults:
  - cem
  - _self_
name: cem_nn
policy: nn
