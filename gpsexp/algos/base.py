"""The algorithm interface (design.md section 5) and shared pieces.

An algorithm is built by ``hydra.utils.instantiate`` from its config (``gpsexp.schema.algos``) as
``cls(task=..., prior=..., samples=..., rng=..., **options)``, or from Python as
``cls(task, cfg, prior, samples, rng, **options)`` with ``cfg`` any form of its options (a dict,
a DictConfig or its dataclass; keyword options override it). It exposes ``iterate() ->
IterationLog`` and ``state_dict() / load_state_dict()`` for checkpoints. The runner owns the loop,
the sample budget, checkpoints and logging; an algorithm never touches MLflow.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from gpsexp.sampling import SampleBatch

__all__ = ["IterationLog", "Algorithm", "Configured", "prior_config", "check_samples", "rng_state",
           "set_rng_state", "batch_summary", "extras_summary", "sample_metrics", "policy_metrics"]


@dataclass
class IterationLog:
    """What one iteration produced.

    iteration: 0-based index; samples: real rollouts used this iteration (all conditions);
    metrics: scalar curves for MLflow (e.g. target_distance, cost, kl, eta, epsilon, time_*_s);
    eval: noise-free evaluation rollouts per condition label (not counted as samples), used by the
    runner for renders; policy_eval: the network policy's noise-free rollouts per training
    condition label (GPS / MDGPS; rendered as policy_<label>).
    """

    iteration: int
    samples: int
    metrics: dict
    eval: dict = field(default_factory=dict)
    policy_eval: dict = field(default_factory=dict)


class Algorithm(Protocol):
    def iterate(self) -> IterationLog: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


def prior_config(prior):
    """The ``prior`` config object (``gpsexp.schema.priors``) of a dataclass, a DictConfig or a
    dict (a plain dict names its option by ``name``; none when it has none)."""
    import dataclasses

    from gpsexp.checks import ConfigError
    from gpsexp.schema import PRIORS, PriorConfig, configure

    if isinstance(prior, PriorConfig):
        return configure(type(prior), prior, "prior.")
    if prior is None:
        raise ConfigError("prior: a prior config is required (e.g. gpsexp.schema.GMMPriorConfig())")
    try:
        from omegaconf import OmegaConf

        kind = OmegaConf.get_type(prior) if OmegaConf.is_config(prior) else None
    except ImportError:  # pragma: no cover
        kind = None
    if not (isinstance(kind, type) and dataclasses.is_dataclass(kind)):
        name = dict(prior).get("name", "none")
        kind = PRIORS.get(name)
        if kind is None:
            raise ConfigError(f"prior={name!r} is not allowed; allowed: {', '.join(PRIORS)}")
    return configure(kind, prior, "prior.")


def check_samples(samples) -> int:
    """``samples`` (rollouts per iteration and condition) as an int >= 1, else one ConfigError line."""
    from gpsexp import checks

    checks.require("samples", samples, checks.positive_int)
    return int(samples)


class Configured:
    """What every algorithm does first: its options as its schema dataclass ``Config`` (keyword
    options over ``cfg``; type and range checks with the full key), the prior config, the sample
    count and the generator. Subclasses set ``Config`` and call ``super().__init__``."""

    Config: type

    def __init__(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        from gpsexp.schema import configure

        self.cfg = configure(self.Config, cfg, "algo.", **options)
        self.prior_cfg = prior_config(prior)
        self.N = check_samples(samples)
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng: a numpy Generator is required (np.random.default_rng(seed))")
        self.task, self.iteration = task, 0

    @property
    def name(self) -> str:
        return self.cfg.name


def rng_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state


def batch_summary(prefix: str, batches: dict[str, SampleBatch]) -> dict:
    """{prefix+metric: mean metric, prefix+cost: mean total cost} over all conditions."""
    return {
        f"{prefix}metric": float(np.mean(np.concatenate([b.metric for b in batches.values()]))),
        f"{prefix}cost": float(np.mean(np.concatenate([b.cost.sum(axis=1) for b in batches.values()]))),
    }


def extras_summary(task, batches: dict[str, SampleBatch], prefix: str = "") -> dict:
    """The task's ``metric_extras`` (e.g. the walker's ``fall_fraction`` and
    ``distance_travelled_upright``), averaged over the conditions' batches (batches: {condition
    label: SampleBatch}; nan-aware), keys prefixed by ``prefix``; {} for tasks without extras."""
    conds = task.conditions_by_label()
    extras = [task.metric_extras(b.X, conds[label]) for label, b in batches.items()]
    out = {}
    for key in extras[0] if extras else ():
        vals = np.array([e[key] for e in extras], dtype=np.float64)
        out[prefix + key] = float(np.nanmean(vals)) if not np.isnan(vals).all() else float("nan")
    return out


def sample_metrics(name: str, batches: dict[str, SampleBatch], evals: dict[str, SampleBatch]) -> dict:
    """The top-level curves every algorithm logs: ``<name>`` and ``cost`` (means over the training
    samples of all conditions) and ``eval_<name>``, ``eval_cost`` (the noise-free evaluation
    rollouts); name = task.metric_name."""
    s, e = batch_summary("", batches), batch_summary("", evals)
    return {name: s["metric"], "cost": s["cost"], f"eval_{name}": e["metric"], "eval_cost": e["cost"]}


def policy_metrics(task, evals: dict[str, SampleBatch], train_labels) -> dict:
    """A policy's noise-free evaluation rollouts (one per condition label): ``policy_<name>``,
    ``policy_cost`` over the training conditions, ``test_<name>``, ``test_cost`` over the others
    (each only if there are some), per condition ``policy_<name>/<label>`` / ``test_<name>/<label>``,
    and the task's extras of each group (``policy_fall_fraction``, ...); name = task.metric_name."""
    name, train_labels = task.metric_name, set(train_labels)
    out = {}
    for prefix, group in (("policy", {k: v for k, v in evals.items() if k in train_labels}),
                          ("test", {k: v for k, v in evals.items() if k not in train_labels})):
        if group:
            g = batch_summary("", group)
            out[f"{prefix}_{name}"], out[f"{prefix}_cost"] = g["metric"], g["cost"]
            for label, b in group.items():
                out[f"{prefix}_{name}/{label}"] = float(b.metric[0])
            out.update(extras_summary(task, group, prefix=f"{prefix}_"))
    return out
