# GMM background dynamics prior (Section 3.2), refit each iteration on recent samples.
name: gmm
max_clusters: 20
min_samples_per_cluster: 40
max_samples: 20        # trajectories kept (current and previous iterations)
strength: 1.0
