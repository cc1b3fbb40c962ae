"""Range checks that a type cannot say, one helper per kind of check (design.md section 6).

A check is a function ``check(value) -> str | None``: None when the value is allowed, else the
phrase that says what is allowed ("a number > 0"). ``require(key, value, check)`` turns a failed
check into one ``ConfigError`` line that names the full key, the value and what is allowed:

    algo.kl_step=nan is not allowed: use a number > 0

The schema (``gpsexp.schema``) attaches checks to its fields; anything else that takes a value
from a user (the policy trainer's keyword arguments, the commands' own keys) uses the same
helpers, so every message has the same form.
"""
from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any, Callable, Iterable

__all__ = ["ConfigError", "Check", "require", "positive", "nonnegative", "positive_int", "nonnegative_int",
           "integer_at_least", "number_in", "one_of", "boolean", "optional", "each", "nonempty", "finite",
           "is_int", "is_number", "describe"]

Check = Callable[[Any], "str | None"]


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming the value and what is allowed."""


def is_int(v) -> bool:
    """An integer, not a bool (YAML's true is not a count)."""
    return isinstance(v, Integral) and not isinstance(v, bool)


def is_number(v) -> bool:
    """A finite real number, not a bool."""
    return isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(float(v))


def require(key: str, value, check: Check | None) -> None:
    """ConfigError ``<key>=<value> is not allowed: use <what>`` unless ``check(value)`` passes."""
    if check is None:
        return
    what = check(value)
    if what is not None:
        raise ConfigError(f"{key}={value!r} is not allowed: use {what}")


def describe(check: Check | None) -> str:
    """What a check allows, in words ("" for no check): the phrase its failure would print."""
    return "" if check is None else getattr(check, "allowed", "")


def _named(fn: Callable, allowed: str) -> Check:
    fn.allowed = allowed
    return fn


def number_in(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
              hi_open: bool = False) -> Check:
    """A finite number in the interval from lo to hi (None: unbounded; open or closed ends)."""
    if lo is not None and hi is None:
        allowed = f"a number {'>' if lo_open else '>='} {lo:g}"
    elif lo is None and hi is not None:
        allowed = f"a number {'<' if hi_open else '<='} {hi:g}"
    elif lo is None:
        allowed = "a finite number"
    else:
        allowed = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"

    def check(v):
        if not is_number(v):
            return allowed
        v = float(v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            return allowed
        if hi is not None and (v >= hi if hi_open else v > hi):
            return allowed
        return None

    return _named(check, allowed)


positive = number_in(0.0, lo_open=True)
nonnegative = number_in(0.0)
finite = number_in()


def integer_at_least(lo: int) -> Check:
    """An integer >= lo."""
    allowed = f"an integer >= {lo}"
    return _named(lambda v: None if is_int(v) and v >= lo else allowed, allowed)


positive_int = integer_at_least(1)
nonnegative_int = integer_at_least(0)


def one_of(*choices) -> Check:
    """One of the given values."""
    allowed = "one of " + ", ".join(str(c) for c in choices)
    return _named(lambda v: None if (isinstance(v, str) or not isinstance(v, (list, dict))) and v in choices
                  and not (isinstance(v, bool) and not any(isinstance(c, bool) for c in choices)) else allowed,
                  allowed)


boolean = _named(lambda v: None if isinstance(v, bool) else "true or false", "true or false")


def optional(check: Check, none_means: str = "null") -> Check:
    """None, or a value that passes ``check``."""
    allowed = f"{none_means} or {describe(check)}"
    return _named(lambda v: None if v is None or check(v) is None else allowed, allowed)


def each(check: Check, min_len: int = 0) -> Check:
    """A list whose every element passes ``check`` (and has at least min_len elements)."""
    allowed = f"a list of {describe(check).replace('a number', 'numbers').replace('an integer', 'integers')}"
    if min_len:
        allowed = f"a non-empty {allowed[2:]}" if min_len == 1 else f"{allowed} (at least {min_len})"

    def check_list(v):
        if isinstance(v, (str, bytes)) or not isinstance(v, Iterable) or isinstance(v, dict):
            return allowed
        items = list(v)
        if len(items) < min_len or any(check(x) is not None for x in items):
            return allowed
        return None

    return _named(check_list, allowed)


def nonempty(what: str = "a non-empty list") -> Check:
    """A list with at least one element."""
    return _named(lambda v: None if isinstance(v, (list, tuple)) and len(v) > 0 else what, what)


def one_line(exc: BaseException, limit: int | None = None) -> str:
    """An exception as one line, ``<type>: <message>`` (whitespace collapsed; at most ``limit``
    characters of message)."""
    msg = " ".join(str(exc).split())
    if limit is not None and len(msg) > limit:
        msg = msg[: limit - 3] + "..."
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__
