# No prior: plain per-time-step linear regression.
name: none
