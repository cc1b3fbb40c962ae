"""The network policy's options: ``algo.policy`` (GPS, MDGPS) and ``algo.network`` (the baselines
on the network, Figure 2). The paper: one hidden layer with the soft rectifier, learned diagonal
noise, trained with LBFGS; it gives neither the width nor the optimizer's settings (ours below).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

from gpsexp import checks as c
from gpsexp.schema.fields import opt

__all__ = ["PolicyConfig", "ACTIVATIONS", "OPTIMIZERS", "TRAIN_DTYPES", "NORMALIZATIONS"]

ACTIVATIONS = ("softplus", "relu", "tanh")
OPTIMIZERS = ("lbfgs", "adam")
TRAIN_DTYPES = ("float32", "float64")
NORMALIZATIONS = ("refit", "frozen")


@dataclass
class PolicyConfig:
    """GaussianMLP(dO, dU, hidden, activation, init_std) and its training (policy/train.py)."""

    hidden: List[int] = opt([40], "hidden layer widths (the paper: one layer; width 40 is ours, as the "
                                  "reference's TF net; algo=gps: [256, 256])", c.each(c.positive_int))
    activation: str = opt("softplus", "hidden nonlinearity (the paper: softplus; algo=gps: relu)", c.one_of(*ACTIVATIONS))
    init_std: float = opt(1.0, "initial policy std per action dimension (the first training sets it in "
                               "closed form)", c.positive)
    optimizer: str = opt("lbfgs", "lbfgs (the paper) or adam (minibatches; the public reference's solver; algo=gps: "
                                        "adam)",
                         c.one_of(*OPTIMIZERS))
    normalization: str = opt("refit", "refit: the observation whitening refitted on each S-step's data and "
                                      "folded into the first layer; frozen: set once", c.one_of(*NORMALIZATIONS))
    lr: float = opt(1.0e-3, "adam: learning rate", c.positive)
    weight_decay: float = opt(0.0, "adam: weight decay |W|^2 / 2 on the weight matrices (the reference: "
                                   "0.005)", c.nonnegative)
    init_steps: int = opt(4000, "adam: steps of the first policy update (algo=gps: 10000)", c.positive_int)
    steps: int = opt(2000, "adam: steps of each later update (warm-started; algo=gps: 3000)", c.positive_int)
    ent_reg: float = opt(0.0, "entropy penalty weight (Section 4): sigma^2 = (1 - ent_reg) / mean precision",
                         c.number_in(0.0, 1.0, hi_open=True))
    init_iterations: int = opt(100, "lbfgs: iterations of the first policy update", c.positive_int)
    iterations: int = opt(200, "lbfgs: iterations of each later update (warm-started; 25 leaves the peg at the "
                               "slot's mouth: docs/experiments/one_hole.md)", c.positive_int)
    tolerance: float = opt(1.0e-7, "lbfgs: tolerance_grad and tolerance_change", c.nonnegative)
    batch_size: Optional[int] = opt(None, "null: full batch (lbfgs; adam: 25), else minibatches of this many "
                                          "points (algo=gps: 256)", c.optional(c.positive_int))
    history: int = opt(10, "lbfgs: memory", c.positive_int)
    train_dtype: str = opt("float32", "the network's precision in training (float32: 2.4-3.3x faster at "
                                      "the same objective)", c.one_of(*TRAIN_DTYPES))
    clock: int = opt(0, "algo=gps / mdgps: the step t as extra network inputs, sin and cos of 2 pi 2^j t / T for "
                        "j < clock (a time-indexed policy, the simplest memory input; 0: stationary, the paper's and "
                        "its presets'; algo=gps and algo=mdgps: 4)",
                     c.nonnegative_int)
    linearization_regularization: float = opt(1.0e-6, "ridge on the state block of the per-step policy "
                                                      "fit", c.nonnegative)
