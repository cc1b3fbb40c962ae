"""``key=value`` command lines for ``gpsexp-eval``, ``gpsexp-report`` and ``gpsexp-demo``, as
``gpsexp`` takes them: values in OmegaConf's syntax (``rollouts=10``, ``figure=[1,2]``), a list key
given twice collects both values, unknown keys and bad values are one line naming the key and what
is allowed, and ``--help`` lists every key with its type, default and meaning, and an example.
"""
from __future__ import annotations

import dataclasses
import sys
import typing

from gpsexp.checks import ConfigError

__all__ = ["parse", "help_text", "HelpRequested"]


class HelpRequested(Exception):
    """``--help`` or ``-h`` was given: print ``help_text`` and exit 0."""


def help_text(prog: str, schema, examples: list[str], extra: str = "") -> str:
    """The command's help: what it does, every key (type, default, meaning) and examples."""
    from gpsexp.schema.docs import fmt_default
    from gpsexp.schema.fields import rows

    lines = [f"{prog}: {' '.join((schema.__doc__ or '').split()).split(': ', 1)[-1]}", "",
             f"usage: {prog} key=value ...", "", "keys (key  type  default  meaning):"]
    table = [(k, t, fmt_default(d), m) for k, t, d, m in rows(schema)]
    width = max(len(k) for k, *_ in table)
    twidth = max(len(t) for _, t, *_ in table)
    dwidth = min(max(len(d) for _, _, d, _ in table), 18)
    for k, t, d, m in table:
        lines.append(f"  {k:<{width}}  {t:<{twidth}}  {d:<{dwidth}}  {m}")
    if extra:
        lines += ["", extra]
    lines += ["", "examples:"] + [f"  {e}" for e in examples]
    return "\n".join(lines)


def _value(text: str):
    """A value in OmegaConf's syntax (numbers, true/false, null, [lists], {maps}); else the text."""
    from omegaconf import OmegaConf

    try:
        return OmegaConf.to_container(OmegaConf.from_dotlist([f"v={text}"]))["v"]
    except Exception:
        return text


def parse(schema, argv: list[str], prog: str, passthrough: tuple[str, ...] = (), prefix_keys: tuple[str, ...] = (),
          base: dict | None = None, base_prefix: str = ""):
    """(the ``schema`` object, the passthrough arguments) of ``key=value`` arguments.

    ``passthrough``: key prefixes handed back untouched (``task.`` overrides of gpsexp-eval);
    ``prefix_keys``: mapping keys of the schema set one entry at a time (``plan.<path>=v``);
    ``base``: values under the command line's (a task config's ``demo:`` section; its errors
    name ``base_prefix``). HelpRequested on ``--help``; ConfigError (one line) on anything else."""
    from gpsexp.schema import configure
    from gpsexp.schema.fields import keys_of

    if any(a in ("-h", "--help") for a in argv):
        raise HelpRequested
    hints = typing.get_type_hints(schema)
    given: dict = {}
    rest: list[str] = []
    for a in argv:
        key, sep, text = a.partition("=")
        if not sep or not key:
            raise ConfigError(f"bad argument {a!r}: use key=value with a key of {', '.join(keys_of(schema))}")
        if key.startswith(passthrough) and passthrough:
            rest.append(a)
            continue
        head, dot, sub = key.partition(".")
        if dot and head in prefix_keys:
            given.setdefault(head, {})[sub] = _value(text)
            continue
        if key not in hints or key == "_target_":
            import difflib

            near = difflib.get_close_matches(key, keys_of(schema), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ConfigError(f"unknown key {key!r}{hint} (keys: {', '.join(keys_of(schema))}"
                              f"{', ' + ', '.join(p + '<key>' for p in passthrough) if passthrough else ''})")
        value = _value(text)
        origin = typing.get_origin(hints[key])
        strings = typing.get_args(hints[key]) == (str,)
        if origin in (list, typing.List) and not isinstance(value, list):
            value = [text if strings else value]  # a list of strings keeps what was typed (ids of digits)
        if origin in (list, typing.List) and key in given:  # a list key given twice collects both
            value = list(given[key]) + list(value)
        if hints[key] is str and not isinstance(value, str):
            value = text  # a string key keeps what was typed (run ids of digits, names)
        given[key] = value
    if base:
        configure(schema, base, base_prefix)  # the base alone: its own keys and values named as such
        merged = dict(base)
        for k, v in given.items():
            merged[k] = {**dict(merged.get(k) or {}), **v} if k in prefix_keys else v
        given = merged
    return configure(schema, given, ""), rest


def run_command(prog: str, schema, argv: list[str] | None, examples: list[str], body, passthrough=(),
                prefix_keys=(), extra_help: str = "") -> int:
    """Parse, print --help, or run ``body(cfg, rest)``; a ConfigError is ``<prog>: error: ...`` and rc 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg, rest = parse(schema, argv, prog, passthrough, prefix_keys)
    except HelpRequested:
        print(help_text(prog, schema, examples, extra_help))
        return 0
    except ConfigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return body(cfg, rest)


def as_dict(cfg) -> dict:
    """A command's config object as a plain dict."""
    return dataclasses.asdict(cfg)
