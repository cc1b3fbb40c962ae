# No prior: plain per-time-step linear regression (the paper's "no prior").
name: none
# window w: pool the samples of steps t-w..t+w into the fit of step t (our extension, not in
# the paper). 0 = the faithful per-step fit. Raise it (e.g. 2-4) when the samples per
# iteration are not more than dX+dU (peg3d: 18, octopus: 69), where the per-step fit is
# underdetermined; it trades variance for bias where the dynamics change within the window.
window: 0
