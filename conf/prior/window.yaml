# Per-time-step background prior (our extension, not in the paper; see
# gpsexp.dynamics.WindowPrior): NIW prior of step t from the buffered trajectories at steps
# t-window..t+window, worth `strength` samples.
name: window
max_samples: 20        # trajectories kept (current and previous iterations)
window: 3
strength: 1.0
