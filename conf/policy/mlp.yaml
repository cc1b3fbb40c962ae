# Neural network policy for guided policy search (gpsexp.policy; paper Section 5, Appendix A).
# The paper: "neural networks with one hidden layer and a soft rectifier nonlinearity
# a = log(1 + exp(z)), with learned diagonal Gaussian noise added to the outputs"; trained with
# LBFGS. It gives neither the hidden width nor the LBFGS settings: those below are ours.
name: mlp
# GaussianMLP(dO, dU, hidden, activation, init_std)
hidden: [40]            # one hidden layer (paper); width 40 is our choice (the reference's TF net uses 40)
activation: softplus    # softplus (paper) | relu | tanh
init_std: 1.0           # initial policy std per action dim (the first training sets it: its optimum
                        # is closed-form, sigma_j^2 = (1 - ent_reg) / mean_i P_i,jj)
# train_policy(..., optimizer, ent_reg, iterations, tolerance, batch_size, history, lr, weight_decay)
optimizer: lbfgs        # lbfgs (the paper) | adam (minibatches; the public reference's solver)
normalization: refit    # refit: the observation whitening refitted on each S-step's training set and
                        # folded into the first layer (the function is unchanged); frozen: set once
lr: 1.0e-3              # adam: learning rate
weight_decay: 0.0       # adam: weight_decay |W|^2 / 2 on the weight matrices (the reference: 0.005)
init_steps: 4000        # adam: steps of the first policy update
steps: 2000             # adam: steps of each later update (warm-started)
ent_reg: 0.0            # entropy penalty weight (Section 4), + ent_reg * H(pi); must be in [0, 1)
init_iterations: 100    # LBFGS iterations of the first policy update (from the random initialization)
iterations: 25          # LBFGS iterations of each later update (warm-started from the previous policy)
tolerance: 1.0e-7       # LBFGS tolerance_grad and tolerance_change
batch_size: null        # lbfgs: null: full batch, else minibatches of this many points; adam: null = 25
history: 10             # LBFGS memory
train_dtype: float32    # float32 | float64: the network's precision during training (float32: a float32
                        # copy is trained, residuals and objective in float64, weights copied back;
                        # 2.4-3.3x faster at the same objective; the public reference trains in float32)
# linearize_policy(..., regularization)
linearization_regularization: 1.0e-6  # ridge on the state block of the per-step policy fit
