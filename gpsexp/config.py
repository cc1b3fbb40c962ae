"""Config validation: bad input stops before any work with one clear line.

``check_overrides(overrides, multirun)`` composes the config for every combination of the command
line overrides (sweeps expanded) and validates each; ``validate(cfg)`` checks the values Hydra
cannot type (positive counts, known algorithm/prior names, URIs).
"""
from __future__ import annotations

import difflib
import itertools
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from gpsexp.paths import conf_dir

__all__ = ["ConfigError", "validate", "check_overrides", "group_options"]

GROUPS = ("task", "algo", "prior")
_MAX_CHECKED_COMBINATIONS = 256


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming the value and what is allowed."""


def group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (conf_dir() / group).glob("*.yaml"))


def _positive_int(cfg, key: str) -> None:
    v = OmegaConf.select(cfg, key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError(f"{key}={v!r} is not allowed: {key} must be a positive integer")


def _nonneg_int(cfg, key: str) -> None:
    v = OmegaConf.select(cfg, key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ConfigError(f"{key}={v!r} is not allowed: {key} must be an integer >= 0")


# task metric types whose value is maximized (distances travelled); the others are distances to a
# target, minimized (tasks.base.Task.metric_goal; the report reads the logged task.metric.type)
MAXIMIZED_METRIC_TYPES = ("displacement", "upright_displacement")
OBJECTIVES = ("task", "policy")  # config ``objective``: what a tuning sweep minimizes


def objective_key(metric: str, which: str, has_test: bool) -> str:
    """The logged key a tuning sweep's ``objective`` reads for a task metric ``metric``: "task",
    the samples' ``metric``; "policy", the noise-free policy's on the held-out conditions
    (``test_<metric>``) when there are some (``has_test``), else on the training ones
    (``policy_<metric>``)."""
    if which not in OBJECTIVES:
        raise ValueError(f"objective={which!r} is not allowed; allowed: {', '.join(OBJECTIVES)}")
    if which == "task":
        return metric
    return f"{'test' if has_test else 'policy'}_{metric}"


def validate(cfg: DictConfig) -> None:
    """Raise ConfigError for values no experiment could run with."""
    for key in ("samples", "seeds", "iterations"):
        _positive_int(cfg, key)
    for key in ("seed", "render_every", "checkpoint_every", "stall_iterations", "video_every"):
        if key in cfg:
            _nonneg_int(cfg, key)
    for key in ("n_jobs", "max_samples", "video_stride"):
        if cfg.get(key) is not None:
            _positive_int(cfg, key)
    for group in GROUPS:
        if not isinstance(cfg.get(group), DictConfig):
            raise ConfigError(f"{group}: missing config group; allowed: {', '.join(group_options(group))}")
    if cfg.prior.get("name") not in ("gmm", "none", "window"):
        raise ConfigError(f"prior.name={cfg.prior.get('name')!r} is not allowed; allowed: gmm, none, window")
    if cfg.prior.name == "gmm":
        for key in ("max_clusters", "min_samples_per_cluster", "max_samples"):
            _positive_int(cfg, f"prior.{key}")
    algo = cfg.algo
    if "_target_" not in algo:
        raise ConfigError(f"algo {algo.get('name')!r} has no _target_ (the algorithm class)")
    for key in ("kl_step", "min_step_mult", "max_step_mult", "init_eta"):
        if key in algo:
            v = algo[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0:
                raise ConfigError(f"algo.{key}={v!r} is not allowed: it must be a positive number")
    for key in ("policy", "network"):  # the network's options, before any task or network is built
        if isinstance(algo.get(key), DictConfig) and "hidden" in algo[key]:
            from gpsexp.policy.options import policy_options

            try:
                policy_options(OmegaConf.to_container(algo[key], resolve=True), prefix=f"algo.{key}.")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
    for key in ("T",):
        _positive_int(cfg, f"task.{key}")
    uri = cfg.get("tracking_uri")
    if uri is not None and not isinstance(uri, str):
        raise ConfigError(f"tracking_uri={uri!r} is not allowed: give a URI string or null")
    obj = cfg.get("objective", "task")
    if obj not in OBJECTIVES:
        raise ConfigError(f"objective={obj!r} is not allowed; allowed: {', '.join(OBJECTIVES)}")
    res = cfg.get("resume")
    if not isinstance(res, (bool, str)):
        raise ConfigError(f"resume={res!r} is not allowed: use true, false or a parent run id")


def _first_line(exc: Exception) -> str:
    return " ".join(str(exc).strip().splitlines()[:1]) or type(exc).__name__


def _explain(exc: Exception, overrides: list[str], cfg_keys: list[str]) -> str:
    """One line for a Hydra composition error."""
    msg = str(exc)
    for group in GROUPS:
        if f"Could not find '{group}/" in msg:
            bad = msg.split(f"'{group}/", 1)[1].split("'", 1)[0]
            return f"unknown {group} {bad!r}; allowed: {', '.join(group_options(group))}"
    if "Could not override '" in msg or ("Key '" in msg and "not in struct" in msg):
        full = (msg.split("Could not override '", 1)[1] if "Could not override '" in msg
                else msg.split("Key '", 1)[1]).split("'", 1)[0]
        parent, _, leaf = full.rpartition(".")
        keys = cfg_keys if not parent else _keys_of(overrides, parent)
        if leaf in keys:  # the key exists (e.g. a dict into the empty tags): Hydra's own reason and hint
            return " ".join(line.strip() for line in msg.strip().splitlines())
        near = difflib.get_close_matches(leaf, keys, n=1)
        hint = f"; did you mean {(parent + '.' if parent else '') + near[0]!r}?" if near else ""
        return f"unknown config key {full!r}{hint} (keys of {parent or 'the config'}: {', '.join(keys)})"
    return _first_line(exc)


def _keys_of(overrides: list[str], node: str) -> list[str]:
    """Keys of a config node after composing the group choices among the overrides."""
    groups = [o for o in overrides if o.split("=", 1)[0] in GROUPS]
    try:
        sub = OmegaConf.select(compose(groups), node)
        return sorted(sub.keys()) if OmegaConf.is_dict(sub) else []
    except Exception:
        return []


def _expand(overrides: list[str]) -> list[list[str]]:
    """All combinations of sweep overrides (a=1,2 b=x,y) as plain override lists."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    choices = []
    for o in parsed:
        key = o.get_key_element()
        if o.is_sweep_override():
            choices.append([f"{key}={v}" for v in o.sweep_string_iterator()])
        else:
            choices.append([o.input_line])
    combos = itertools.product(*choices) if choices else [()]
    return [list(c) for c in itertools.islice(combos, _MAX_CHECKED_COMBINATIONS)]


def compose(overrides: list[str]) -> DictConfig:
    """The composed config (without the hydra node) for plain overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=overrides)


def check_overrides(overrides: list[str], multirun: bool = False) -> list[DictConfig]:
    """The composed config of every combination of the overrides (sweeps expanded); ConfigError
    (one line) if any of them is not a valid config."""
    base = OmegaConf.load(Path(conf_dir()) / "config.yaml")
    cfg_keys = sorted(k for k in base if k not in ("defaults", "hydra")) + list(GROUPS)
    plain = [o for o in overrides if not o.startswith("hydra.") and not o.startswith("hydra/")]
    try:
        combos = _expand(plain) if multirun else [plain]
    except Exception as exc:
        raise ConfigError(f"malformed override: {_first_line(exc)}") from None
    configs = []
    for combo in combos:
        try:
            cfg = compose(combo)
        except Exception as exc:
            raise ConfigError(_explain(exc, combo, cfg_keys)) from None
        try:
            validate(cfg)
        except ConfigError:
            raise
        except Exception as exc:  # e.g. an interpolation that cannot resolve
            raise ConfigError(f"invalid config: {_first_line(exc)}") from None
        configs.append(cfg)
    return configs
