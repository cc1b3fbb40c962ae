"""Hostile input, systematically: every key of every command (gpsexp's top level, each algorithm,
the priors, the policy, the mechanisms and the task; gpsexp-eval, gpsexp-report and gpsexp-demo)
fed malformed values of every kind (wrong type, NaN, infinity, negative, zero, empty, huge, nested
wrongly, stray text). Each is refused before any work with rc 2 and one line naming the key, or is
a value the key allows; never a traceback, never a value of the wrong kind let through (NaN or
text into a number, a list into a flag). Seeded (derandomized) and bounded in examples."""
from __future__ import annotations

import dataclasses
import io
import math
import typing
from contextlib import redirect_stderr, redirect_stdout

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpsexp import cli, commandline
from gpsexp.checks import ConfigError
from gpsexp.schema import ALGOS, Config, GMMPriorConfig, TaskConfig, WindowPriorConfig
from gpsexp.schema.commands import DemoConfig, EvalConfig, ReportConfig
from gpsexp.schema.fields import public_fields

ACCEPTED = 99  # _hydra_main stubbed: the value passed every check and the launch would start

FIXED = ["abc", "nan", "inf", "-inf", "-1", "0", "-0.5", "''", "[]", "{}", "[[1,[2]],3]", "{a: 1}", "1e400",
         "99999999999999999999", "null", "[abc]", "true", "1.5", "[1,2,3]", "${oops}", "'", "[nan]"]


def _fmt(v) -> str:
    return "[" + ",".join(_fmt(x) for x in v) + "]" if isinstance(v, list) else str(v)


VALUES = st.one_of(
    st.sampled_from(FIXED),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10**30, max_value=10**30).map(str),
    st.recursive(st.integers(-3, 3) | st.just("x") | st.just(float("nan")), lambda c: st.lists(c, max_size=3),
                 max_leaves=6).map(_fmt),
    st.text(alphabet="ab01-_.:/ ", min_size=0, max_size=6),
)


def _leaves(schema, prefix: str):
    """(dotted key, type hint) of every leaf field of a schema, nested groups expanded."""
    hints = typing.get_type_hints(schema)
    for f in public_fields(schema):
        hint = hints[f.name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            yield from _leaves(hint, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", hint


def _kind(hint) -> str:
    """int, float, bool, or other (strings, lists, maps, Any: no wrong kind to check here)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    base = args[0] if typing.get_origin(hint) is typing.Union and len(args) == 1 else hint
    return {int: "int", float: "float", bool: "bool"}.get(base, "other")


def _wrong_kind(kind: str, text: str) -> bool:
    """Whether no key of this kind may take the value typed as ``text``."""
    v = commandline._value(text)
    if kind == "bool":
        return not isinstance(v, bool)
    if kind in ("int", "float"):
        if v is None:
            return False  # an Optional key's null (a required number refuses it on its own)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return True
        if isinstance(v, float) and math.isnan(v):
            return True
        return kind == "int" and isinstance(v, float) and not v.is_integer()
    return False


GPSEXP = ([(["task=reach2d"], k, h) for k, h in _leaves(Config, "") if not k.startswith("task.")]
          + [(["task=reach2d", f"algo={name}"], k, h) for name, sch in ALGOS.items() for k, h in _leaves(sch, "algo.")]
          + [(["task=reach2d", "prior=gmm"], k, h) for k, h in _leaves(GMMPriorConfig, "prior.")]
          + [(["task=reach2d", "prior=window"], k, h) for k, h in _leaves(WindowPriorConfig, "prior.")]
          + [(["task=reach2d"], k, h) for k, h in _leaves(TaskConfig, "task.")]
          + [([], g, str) for g in ("task", "algo", "prior")])
GPSEXP = list({k: (b, k, h) for b, k, h in reversed(GPSEXP)}.values())  # a key the algorithms share: once
COMMANDS = {"gpsexp-eval": (EvalConfig, ["run=abc"]), "gpsexp-report": (ReportConfig, []),
            "gpsexp-demo": (DemoConfig, [])}
OTHERS = [(prog, k, h) for prog, (sch, _) in COMMANDS.items() for k, h in _leaves(sch, "") if k not in ("plan", "init")]


def _gpsexp(monkeypatch, argv: list[str]) -> tuple[int, str]:
    def started():
        raise SystemExit(ACCEPTED)

    monkeypatch.setattr(cli, "_hydra_main", started)
    err, out = io.StringIO(), io.StringIO()
    with redirect_stderr(err), redirect_stdout(out):
        try:
            cli.main(argv)
            rc = 0
        except SystemExit as exc:
            rc = exc.code
    return rc, err.getvalue().strip()


def _check(prog: str, key: str, kind: str, text: str, rc, err: str) -> None:
    case = f"{prog} {key}={text!r}"
    assert rc in (2, ACCEPTED), f"{case}: rc {rc}: {err[-500:]}"
    if rc == ACCEPTED:
        assert not _wrong_kind(kind, text), f"{case}: accepted a value of the wrong kind for a {kind}"
        return
    assert len(err.splitlines()) == 1 and err.startswith(f"{prog}: error: "), f"{case}: {err[-800:]}"
    assert "Traceback" not in err and "_target_" not in err, f"{case}: {err}"
    leaf = key.split(".")[-1]
    assert leaf in err, f"{case}: the line does not name {leaf!r}: {err}"


@settings(max_examples=150, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=st.sampled_from(GPSEXP), text=VALUES)
def test_gpsexp_refuses_every_malformed_value_of_every_key_in_one_line(case, text, monkeypatch, tmp_path):
    base, key, hint = case
    monkeypatch.chdir(tmp_path)  # an accepted output_root of stray text is created here
    rc, err = _gpsexp(monkeypatch, [*base, f"{key}={text}", f"output_root={tmp_path}"] if key != "output_root"
                      else [*base, f"{key}={text}"])
    _check("gpsexp", key, _kind(hint), text, rc, err)


@settings(max_examples=300, derandomize=True, deadline=None, database=None)
@given(case=st.sampled_from(OTHERS), text=VALUES)
def test_the_other_commands_refuse_every_malformed_value_of_every_key_in_one_line(case, text):
    prog, key, hint = case
    schema, required = COMMANDS[prog]
    try:
        commandline.parse(schema, [*required, f"{key}={text}"], prog)
        rc, err = ACCEPTED, ""
    except ConfigError as exc:
        rc, err = 2, f"{prog}: error: {exc}"
    _check(prog, key, _kind(hint), text, rc, err)


@pytest.mark.parametrize("text", ["[[1,[2]],3]", "nan"])
def test_every_gpsexp_key_refuses_a_nested_list_and_every_number_key_nan(monkeypatch, tmp_path, text):
    """Every key once, beside the random draws: a nested list fits no key but a list or Any one;
    NaN fits no number."""
    bad = []
    for base, key, hint in GPSEXP:
        kind = _kind(hint)
        if text == "nan" and kind not in ("int", "float"):
            continue
        rc, err = _gpsexp(monkeypatch, [*base, f"{key}={text}", f"output_root={tmp_path}"])
        try:
            _check("gpsexp", key, kind, text, rc, err)
        except AssertionError as exc:
            bad.append(str(exc).splitlines()[0])
    assert not bad, "\n".join(bad)
