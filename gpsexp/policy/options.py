"""The network policy's options (conf/policy/mlp.yaml, under algo.policy or algo.network): the
defaults, their one-line validation, and the keyword arguments of ``train_policy`` they select.

``policy_options(given, prefix)`` returns the defaults updated by ``given`` (without ``name``),
validated; ``prefix`` is the config path in the errors ("algo.policy."). ``train_kwargs(opts,
first)`` gives the optimizer's budget (LBFGS ``iterations`` / ``init_iterations`` or Adam
``steps`` / ``init_steps``; ``first``: the first update) and the rest of train_policy's options.
"""
from __future__ import annotations

import math

__all__ = ["POLICY_DEFAULTS", "POLICY_KEYS", "NORMALIZATIONS", "ACTIVATIONS", "OPTIMIZERS", "TRAIN_DTYPES",
           "policy_options", "train_kwargs", "check_optimizer", "check_train_dtype", "check_network"]

ACTIVATIONS = ("softplus", "relu", "tanh")
OPTIMIZERS = ("lbfgs", "adam")
TRAIN_DTYPES = ("float32", "float64")

POLICY_DEFAULTS = {"hidden": [40], "activation": "softplus", "init_std": 1.0, "ent_reg": 0.0,
                   "iterations": 25, "init_iterations": 100, "tolerance": 1e-7, "batch_size": None, "history": 10,
                   "linearization_regularization": 1e-6, "train_dtype": "float32", "optimizer": "lbfgs",
                   "lr": 1e-3, "weight_decay": 0.0, "steps": 2000, "init_steps": 4000, "normalization": "refit"}
POLICY_KEYS = {"name", *POLICY_DEFAULTS}
NORMALIZATIONS = ("refit", "frozen")


def check_train_dtype(train_dtype, name: str = "train_dtype") -> str:
    """train_dtype as given if it is "float32" or "float64" (``train_policy``); ``name`` is the
    option's name in the error."""
    if not isinstance(train_dtype, str) or train_dtype not in TRAIN_DTYPES:
        raise ValueError(f"{name}: expected one of {', '.join(TRAIN_DTYPES)}, got {train_dtype!r}")
    return train_dtype


def check_optimizer(optimizer, lr, weight_decay, prefix: str = "") -> None:
    """One-line errors for the optimizer options (``prefix``: the config path, e.g. "algo.policy.")."""
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"{prefix}optimizer={optimizer!r} is not allowed; allowed: {', '.join(OPTIMIZERS)}")
    for name, v, lo_ok in (("lr", lr, False), ("weight_decay", weight_decay, True)):
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and (v >= 0 if lo_ok else v > 0)
        if not ok:
            raise ValueError(f"{prefix}{name}={v!r} is not allowed: use a number {'>= 0' if lo_ok else '> 0'}")


def check_network(hidden, activation, init_std, prefix: str = "") -> None:
    """One-line errors for the network's shape: hidden widths (a list of integers >= 1), the
    activation (ACTIVATIONS) and the initial standard deviation (> 0)."""
    if not isinstance(hidden, (list, tuple)) or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden):
        raise ValueError(f"{prefix}hidden={hidden!r} is not allowed: use a list of integers >= 1, e.g. [40]")
    if activation not in ACTIVATIONS:
        raise ValueError(f"{prefix}activation={activation!r} is not allowed; allowed: {', '.join(ACTIVATIONS)}")
    if isinstance(init_std, bool) or not isinstance(init_std, (int, float)) or not init_std > 0:
        raise ValueError(f"{prefix}init_std={init_std!r} is not allowed: use a number > 0")


def _positive_int(prefix: str, key: str, v, allow_none: bool = False) -> None:
    if v is None and allow_none:
        return
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"{prefix}{key}={v!r} is not allowed: use {'null or ' if allow_none else ''}an integer >= 1")


def policy_options(given: dict | None, prefix: str = "algo.policy.") -> dict:
    """The validated options: defaults updated by ``given`` (unknown keys are an error)."""
    given = {k: v for k, v in dict(given or {}).items() if k != "name"}
    bad = sorted(set(given) - set(POLICY_DEFAULTS))
    if bad:
        raise ValueError(f"{prefix.rstrip('.')}: unknown option(s) {bad}; allowed: {', '.join(sorted(POLICY_DEFAULTS))}")
    p = {**POLICY_DEFAULTS, **given}
    check_network(p["hidden"], p["activation"], p["init_std"], prefix)
    e = p["ent_reg"]
    if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 <= e < 1:
        raise ValueError(f"{prefix}ent_reg={e!r} is not allowed: use a number in [0, 1)")
    check_train_dtype(p["train_dtype"], f"{prefix}train_dtype")
    check_optimizer(p["optimizer"], p["lr"], p["weight_decay"], prefix)
    for key in ("steps", "init_steps", "iterations", "init_iterations"):
        _positive_int(prefix, key, p[key])
    _positive_int(prefix, "batch_size", p["batch_size"], allow_none=True)
    if p["normalization"] not in NORMALIZATIONS:
        raise ValueError(f"{prefix}normalization={p['normalization']!r} is not allowed; allowed: {', '.join(NORMALIZATIONS)}")
    return p


def train_kwargs(p: dict, first: bool) -> dict:
    """train_policy's keyword arguments of options ``p`` (``first``: the first update's budget)."""
    if p["optimizer"] == "adam":
        budget = p["init_steps"] if first else p["steps"]
    else:
        budget = p["init_iterations"] if first else p["iterations"]
    return {"iterations": budget, "optimizer": p["optimizer"], "lr": p["lr"], "weight_decay": p["weight_decay"],
            "batch_size": p["batch_size"], "tolerance": p["tolerance"], "history": p["history"],
            "train_dtype": p["train_dtype"], "refit_normalization": p["normalization"] == "refit"}
