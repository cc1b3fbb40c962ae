"""Config composition and validation: bad input stops before any work with one clear line.

The schema (``gpsexp.schema``, registered here with Hydra's ConfigStore) makes Hydra reject a
wrong type or an unknown key when it composes; ``validate(cfg)`` runs the range checks a type
cannot say; ``explain(exc)`` turns any composition error into one line that names the full key and
what is allowed (an unknown group option lists the options; key lists never show internals).
``check_overrides(overrides, multirun)`` composes and validates every combination of the command
line overrides (sweeps expanded).
"""
from __future__ import annotations

import difflib
import itertools
import re

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from gpsexp import schema
from gpsexp.checks import ConfigError
from gpsexp.paths import conf_dir
from gpsexp.schema import GROUPS as SCHEMA_GROUPS
from gpsexp.schema.tasks import MAXIMIZED_METRIC_TYPES
from gpsexp.schema.top import OBJECTIVES, objective_key

__all__ = ["ConfigError", "validate", "check_overrides", "group_options", "compose", "explain",
           "MAXIMIZED_METRIC_TYPES", "OBJECTIVES", "objective_key"]

schema.register()

GROUPS = ("task", "algo", "prior")  # the groups every config selects
_MAX_CHECKED_COMBINATIONS = 256


def group_options(group: str) -> list[str]:
    """The options of a config group: its YAML files in ``conf/<group>`` and its schema entries."""
    files = {p.stem for p in (conf_dir() / group).glob("*.yaml")}
    return sorted(files | set(SCHEMA_GROUPS.get(group, {})))


def validate(cfg: DictConfig) -> None:
    """ConfigError (one line, the full key) for values no experiment could run with: the schema's
    types (interpolations resolved) and range checks."""
    for group in GROUPS:
        node = cfg.get(group) if isinstance(cfg, DictConfig) else None
        if not isinstance(node, DictConfig):
            raise ConfigError(f"{group}: missing config group; allowed: {', '.join(group_options(group))}")
    _reject_added_keys(cfg, "")
    try:
        obj = OmegaConf.to_object(cfg)
    except OmegaConfBaseException as exc:
        raise ConfigError(schema.omegaconf_error(exc)) from None
    except Exception as exc:  # e.g. an interpolation that cannot resolve
        raise ConfigError(f"invalid config: {_first_line(exc)}") from None
    if isinstance(obj, dict):  # a primary config without the schema (another --config-dir)
        return
    schema.check_tree(obj)


def _reject_added_keys(node: DictConfig, prefix: str) -> None:
    """Hydra's ``+key=value`` adds a key even to a structured node: ConfigError for any key that a
    node's schema does not have (the same line as a misspelled key)."""
    kind = OmegaConf.get_type(node)
    known = set(getattr(kind, "__dataclass_fields__", {}) or ())
    for key in node.keys():
        if known and key not in known:
            raise ConfigError(_unknown_line(prefix.rstrip("."), str(key), schema.keys_of(kind)))
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_missing() and not child._is_none():
            _reject_added_keys(child, f"{prefix}{key}.")


def _unknown_line(parent: str, part: str, keys: list[str]) -> str:
    """``unknown config key '<parent>.<part>'``, a close match or the other options that have the
    key, and the keys of the parent."""
    key = f"{parent}.{part}" if parent else part
    near = difflib.get_close_matches(part, keys, n=1)
    hint = f"; did you mean {(parent + '.' if parent else '') + near[0]!r}?" if near else ""
    others = _options_with(parent, part)
    if others and not near:
        shown = ", ".join(f"{parent}={o}" for o in others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        hint = f" (a key of {shown})"
    where = f"keys of {parent}" if parent else "top-level keys"
    listed = f" ({where}: {', '.join(keys)})" if keys else f" ({parent} has no keys)"
    return f"unknown config key {key!r}{hint}{listed}"


def _first_line(exc: BaseException) -> str:
    return " ".join(str(exc).strip().splitlines()[:1]) or type(exc).__name__


def _node_keys(node) -> list[str]:
    """The keys a user may set in a composed node: the schema's for a structured node, else its own
    (never ``_target_``)."""
    kind = OmegaConf.get_type(node)
    if isinstance(kind, type) and hasattr(kind, "__dataclass_fields__"):
        return schema.keys_of(kind)
    return sorted(k for k in node.keys() if k not in ("_target_", "defaults"))


def _unknown_key(full: str, overrides: list[str]) -> str:
    """``unknown config key`` for ``full``: the first component that does not exist, a close match
    and the keys of its parent."""
    groups = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") in GROUPS + ("preset",)]
    try:
        root = compose(groups)
    except Exception:
        root = None
    parts = full.split(".")
    parent, node = "", root
    for i, part in enumerate(parts):
        child = node.get(part) if isinstance(node, DictConfig) else None
        if not isinstance(node, DictConfig) or part not in node or (i < len(parts) - 1 and not isinstance(child, DictConfig)):
            keys = [k for k in (_node_keys(node) if isinstance(node, DictConfig) else []) if k != "hydra"]
            if node is root:
                keys = sorted(set(keys) | set(GROUPS))
            return _unknown_line(parent, part, keys)
        parent, node = (f"{parent}.{part}" if parent else part), child
    if isinstance(node, DictConfig) and not hasattr(OmegaConf.get_type(node), "__dataclass_fields__"):
        return (f"config key {full!r} cannot be set this way: it is a mapping; set one entry per "
                f"override, +{full}.<name>=<value>")
    return f"config key {full!r} cannot be set this way"


def _options_with(group: str, key: str) -> list[str]:
    """The options of schema group ``group`` (algo, prior) that have ``key``."""
    return [name for name, sch in SCHEMA_GROUPS.get(group, {}).items() if key in schema.keys_of(sch)]


def explain(exc: BaseException, overrides: list[str] | None = None) -> str:
    """One line for a Hydra composition error (``compose`` or ``hydra.main``)."""
    overrides = list(overrides or [])
    msg = str(exc)
    m = re.search(r"Could not find '([\w/]+)/([^']+)'", msg)
    if m:
        group, bad = m.groups()
        options = group_options(group) if not group.startswith("hydra") else re.findall(r"^\t(\S+)$", msg, re.M)
        return f"unknown {group} {bad!r}; allowed: {', '.join(options) or '(none)'}"
    m = re.search(r"Could not override '([^']+)'", msg) or re.search(r"Could not append to config\. An item is already at '([^']+)'", msg)
    if m and "already at" not in m.group(0):
        return _unknown_key(m.group(1), overrides)
    m = re.search(r"Key '([^']+)' (?:not in|is not in struct)", msg)
    cause = exc.__cause__ or exc.__context__
    if isinstance(cause, OmegaConfBaseException):
        line = schema.omegaconf_error(cause)
        if line.startswith("unknown config key"):
            return _unknown_key(str(getattr(cause, "full_key", "") or line.split("'")[1]), overrides)
        return line
    if isinstance(exc, OmegaConfBaseException):
        return schema.omegaconf_error(exc)
    if m:
        return f"unknown config key {m.group(1)!r}"
    return " ".join(line.strip() for line in msg.strip().splitlines()[:2]) or type(exc).__name__


def _check_group_choices(overrides: list[str]) -> None:
    """ConfigError (one line) for a config group (task, algo, prior, preset) set to anything but
    an option's name (a number, null, a nested list): Hydra would stop on it with a message that
    names neither the group nor its options."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception:
        return  # malformed syntax: reported with the rest below
    for o in parsed:
        group = o.key_or_group.split("@", 1)[0]
        options = group_options(group) if group in (*GROUPS, "preset") else []
        if not options or o.is_delete():
            continue
        values = list(o.sweep_iterator()) if o.is_sweep_override() else [o.value()]
        if group == "preset" and len(values) == 1 and isinstance(values[0], list):
            values = values[0]  # +preset=[a,b]: several presets at once
        if not values or not all(isinstance(v, str) and v for v in values):
            raise ConfigError(f"{o.input_line} is not allowed: {group} is one of {', '.join(options)}")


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


def _strict_booleans(overrides: list[str], cfg: DictConfig) -> None:
    """OmegaConf turns an integer into a boolean (relative_lambda=3 is true): a boolean key given a
    value that is not true or false is refused."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf.nodes import BooleanNode

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception:
        return
    for o in parsed:
        key = o.key_or_group
        if o.is_sweep_override() or o.package or "." not in key and key in GROUPS:
            continue
        parent, _, leaf = key.rpartition(".")
        try:
            holder = OmegaConf.select(cfg, parent) if parent else cfg
            node = holder._get_node(leaf) if isinstance(holder, DictConfig) else None
        except Exception:
            continue
        value = o.value()
        if isinstance(node, BooleanNode) and not isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is not allowed: use true or false")


def check_overrides(overrides: list[str], multirun: bool = False) -> list[DictConfig]:
    """The composed config of every combination of the overrides (sweeps expanded); ConfigError
    (one line) if any of them is not a valid config."""
    plain = [o for o in overrides if not o.startswith("hydra.") and not o.startswith("hydra/")]
    _check_group_choices(plain)
    try:
        combos = _expand(plain) if multirun else [plain]
    except Exception as exc:
        raise ConfigError(f"malformed override: {_first_line(exc)}") from None
    configs = []
    for combo in combos:
        try:
            cfg = compose(combo)
        except Exception as exc:
            raise ConfigError(explain(exc, combo)) from None
        _strict_booleans(combo, cfg)
        validate(cfg)
        configs.append(cfg)
    return configs
