# GMM background dynamics prior (Section 3.2), refit each iteration on recent samples.
name: gmm
max_clusters: 20
min_samples_per_cluster: 40
max_samples: 20        # trajectories kept (current and previous iterations)
strength: 1.0
# Covariance shrinkage of the GMM's clusters: nu pseudo-points towards the covariance of all
# buffered points, Sigma_k = (scatter_k + nu S_data) / (W_k + nu). null = nu = D (the point
# dimension 2 dX + dU; on the octopus, D = 119, a cluster of ~100 points is then more than
# half the global covariance); 0 = none (the paper and the reference); or any number >= 0.
shrinkage: null
# EM stops when the per-point objective changes by <= tol * max(1, |F|) (or after 100 EM
# iterations). 1e-3 halves the EM iterations (octopus, swimmer) at a one-step prediction error
# within ~1% of 1e-4 (octopus: +1.2% over 4 GMM seeds; peg2d/peg3d/swimmer: unchanged).
tol: 1.0e-4
# EM runs on every stride-th time step of each buffered trajectory, each point weighted stride
# (K, the regularization and the shrinkage stay those of the full buffer). 1 = every point, as
# the paper; a task may set its own default (task.prior_defaults.gmm.stride: peg3d's is 4, its
# 100 Hz neighbouring steps being nearly the same point); see the README's speed section.
stride: ${oc.select:task.prior_defaults.gmm.stride,1}
