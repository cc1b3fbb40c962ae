"""The schema's building blocks: a field with its meaning and range check, and the tree walks.

``opt(default, help, check)`` is a dataclass field whose metadata holds a one-line meaning (for
docs/configuration.md and ``--help``) and a check from ``gpsexp.checks``. ``check_tree(obj,
prefix)`` runs every field's check and every dataclass's ``cross_checks()`` on a built config
object, with the full key in each message; ``rows(schema)`` lists (key, type, default, meaning)
for the docs. Plain dataclasses and no Hydra or OmegaConf here: the math core reads its defaults
from the schema (``gpsexp.dynamics`` from ``schema.priors``); ``gpsexp.schema.build`` holds what
needs OmegaConf.
"""
from __future__ import annotations

import copy
import dataclasses
import typing
from typing import Any, Iterator

from gpsexp.checks import Check, ConfigError, describe, require

__all__ = ["opt", "check_tree", "rows", "field_row", "keys_of", "public_fields", "schema_at", "MISSING", "INTERNAL"]

INTERNAL = ("_target_",)
MISSING = "???"  # OmegaConf's marker of a value that must be given (omegaconf.MISSING)


def opt(default: Any = MISSING, help: str = "", check: Check | None = None) -> Any:
    """A schema field: its default (lists and dicts copied per instance), its one-line meaning
    and its range check (``gpsexp.checks``)."""
    meta = {"help": help, "check": check}
    if isinstance(default, (list, dict)) or (dataclasses.is_dataclass(default) and not isinstance(default, type)):
        return dataclasses.field(default_factory=lambda d=default: copy.deepcopy(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def inherit(schema, name: str, default: Any) -> Any:
    """The field ``name`` of ``schema`` (a base class) with another default, its meaning and check kept."""
    f = schema.__dataclass_fields__[name]
    return opt(default, f.metadata.get("help", ""), f.metadata.get("check"))


def public_fields(schema) -> list[dataclasses.Field]:
    """The fields a user sets (not ``_target_``)."""
    return [f for f in dataclasses.fields(schema) if f.name not in INTERNAL]


def keys_of(schema) -> list[str]:
    """The keys of a schema a user may set, sorted (no internals such as ``_target_``)."""
    return sorted(f.name for f in public_fields(schema))


def schema_at(schema, path: str):
    """The dataclass of the nested group at dotted ``path`` under ``schema`` ("" : the schema
    itself), or None where the path leaves the groups."""
    for part in [p for p in path.split(".") if p]:
        hint = typing.get_type_hints(schema).get(part) if dataclasses.is_dataclass(schema) else None
        if not (isinstance(hint, type) and dataclasses.is_dataclass(hint)):
            return None
        schema = hint
    return schema


def check_tree(obj, prefix: str = "") -> None:
    """Every field check and every ``cross_checks()`` of the dataclass ``obj`` and of the
    dataclasses nested in it; ConfigError (one line, the full key) at the first failure."""
    if not dataclasses.is_dataclass(obj):
        return
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            check_tree(v, f"{prefix}{f.name}.")
        else:
            require(prefix + f.name, v, f.metadata.get("check"))
    cross = getattr(obj, "cross_checks", None)
    if cross is not None:
        for key, message in cross():
            raise ConfigError(f"{prefix}{key}: {message}")


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return "any"
    if origin is typing.Union and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        return f"{_type_name(inner[0])} or null" if len(inner) == 1 else "any"
    if origin in (list, typing.List):
        return f"list of {_type_name(args[0])}" if args else "list"
    if origin in (dict, typing.Dict):
        return "mapping"
    if dataclasses.is_dataclass(tp):
        return "group"
    return getattr(tp, "__name__", str(tp)).replace("str", "string")


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return MISSING


def field_row(f: dataclasses.Field, tp, prefix: str = "") -> tuple[str, str, Any, str]:
    """(key, type, default, meaning) of one field; the meaning ends with what its check allows."""
    meaning = f.metadata.get("help", "")
    allowed = describe(f.metadata.get("check"))
    if allowed and allowed not in meaning:
        meaning = f"{meaning} ({allowed})" if meaning else allowed
    return prefix + f.name, _type_name(tp), _default(f), meaning


def rows(schema: type, prefix: str = "", defaults=None) -> Iterator[tuple[str, str, Any, str]]:
    """(key, type, default, meaning) of every field a user sets, nested groups flattened with
    their prefix; a nested group's defaults are those of its field's default instance (an
    algorithm may set its own: GPS's network), ``defaults`` for the top level's."""
    hints = typing.get_type_hints(schema)
    defaults = defaults if dataclasses.is_dataclass(defaults) else None
    for f in public_fields(schema):
        tp = hints.get(f.name, Any)
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            yield from rows(tp, f"{prefix}{f.name}.", getattr(defaults, f.name) if defaults is not None else _default(f))
        else:
            key, kind, default, meaning = field_row(f, tp, prefix)
            yield key, kind, (getattr(defaults, f.name) if defaults is not None else default), meaning
