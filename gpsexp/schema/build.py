"""Config objects from dicts, DictConfigs and dataclasses, with one-line errors (needs OmegaConf)."""
from __future__ import annotations

import dataclasses
import re
import typing
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from gpsexp.checks import ConfigError
from gpsexp.schema.fields import check_tree, keys_of, schema_at

__all__ = ["configure", "omegaconf_error"]


_TYPE_WORDS = {"Float": "a number", "Integer": "an integer", "Boolean": "true or false", "String": "a string"}
_PATTERNS = (
    (re.compile(r"Value '(.*)' of type '\w+' could not be converted to (\w+)"),
     lambda m: (m.group(1), _TYPE_WORDS.get(m.group(2), m.group(2).lower()))),
    (re.compile(r"Value '(.*)' is not a valid bool"), lambda m: (m.group(1), "true or false")),
    (re.compile(r"(?:Invalid value assigned|Invalid type assigned).*(?:ListConfig|list)"), lambda m: (None, "a list")),
    (re.compile(r"Cannot convert '\w+' to string: '(.*)'"), lambda m: (m.group(1), "a string")),
    (re.compile(r"Merge error: (\w+) is not a subclass of \w+\. value: (.*)"),
     lambda m: (m.group(2), "a group of keys (key.<name>=value)")),
    (re.compile(r"Non optional field cannot be assigned None"), lambda m: ("None", "a value (this key takes no null)")),
    (re.compile(r"Cannot assign (\w+) to Dict"), lambda m: (None, "a mapping ({key: value, ...})")),
    (re.compile(r"Incompatible value '(.*)' for field of type '(\w+)'"),
     lambda m: (m.group(1), {"float": "a number", "int": "an integer", "bool": "true or false",
                             "str": "a string"}.get(m.group(2), m.group(2)))),
)


def omegaconf_error(exc: Exception, prefix: str = "") -> str:
    """One line for OmegaConf's type and key errors: the full key, the value and what is allowed
    (``algo.kl_step='abc' is not allowed: use a number``), or ``unknown config key '<key>'``."""
    key = str(getattr(exc, "full_key", None) or "")
    full = prefix + key if key else prefix.rstrip(".")
    text = str(exc).strip()
    msg = text.splitlines()[0] if text else type(exc).__name__
    if ("not in" in msg and "Key '" in msg) or "Key '" in msg and "is not in struct" in msg:  # an unknown key
        return f"unknown config key {full!r}"
    if "missing mandatory value" in msg.lower():
        if not key:  # to_object names the field at the end of its message
            key = msg.rsplit(":", 1)[-1].strip()
            full = prefix + key
        return f"{full}: a value is required here"
    for pattern, explain in _PATTERNS:
        m = pattern.search(text)
        if m:
            value, what = explain(m)
            shown = "" if value is None else f"={value!r}"
            return f"{full}{shown} is not allowed: use {what}"
    return f"{full}: {msg}" if full else msg


def _as_container(given) -> Any:
    if given is None:
        return {}
    if dataclasses.is_dataclass(given) and not isinstance(given, type):
        return given
    if isinstance(given, DictConfig):
        return given
    return dict(given)


def _strict_booleans(schema, given, prefix: str) -> None:
    """OmegaConf turns 3 or "yes" into true: a boolean field given anything but a bool is refused
    (nested groups included)."""
    if given is None or not dataclasses.is_dataclass(schema):
        return
    items = (given.items() if isinstance(given, dict) else
             {f.name: getattr(given, f.name) for f in dataclasses.fields(given)}.items()
             if dataclasses.is_dataclass(given) else given.items() if isinstance(given, DictConfig) else ())
    hints = typing.get_type_hints(schema)
    for key, value in items:
        tp = hints.get(key)
        if tp is bool and not isinstance(value, bool) and not (isinstance(value, str) and value.startswith("${")):
            raise ConfigError(f"{prefix}{key}={value!r} is not allowed: use true or false")
        if isinstance(tp, type) and dataclasses.is_dataclass(tp) and isinstance(value, (dict, DictConfig)):
            _strict_booleans(tp, value, f"{prefix}{key}.")


def configure(schema: type, given=None, prefix: str = "", **overrides):
    """The ``schema`` dataclass filled in from ``given`` (a dict, DictConfig or dataclass; keys the
    schema does not have are an error) and ``overrides``, type-checked by OmegaConf, interpolations
    resolved, every range check run: the config object an algorithm, prior or task keeps. Errors
    are one ConfigError line with ``prefix`` + the key."""
    _strict_booleans(schema, given, prefix)
    _strict_booleans(schema, overrides, prefix)
    base = OmegaConf.structured(schema)
    try:
        merged = OmegaConf.merge(base, _as_container(given), overrides)
        obj = OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        msg = omegaconf_error(exc, prefix)
        if msg.startswith("unknown config key"):
            parent = str(getattr(exc, "full_key", "") or "").rpartition(".")[0]
            node = schema_at(schema, parent)
            if node is not None:
                msg += f"; allowed: {', '.join(keys_of(node))}"
        raise ConfigError(msg) from None
    check_tree(obj, prefix)
    return obj


