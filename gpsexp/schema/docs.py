"""docs/configuration.md, generated from the schema: every key, its type, default and meaning.

    python -m gpsexp.schema.docs > docs/configuration.md

``tests/test_docs.py`` fails when the page and the schema differ. ``table(schema)`` is also what
the commands' ``--help`` prints.
"""
from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

from gpsexp.schema.fields import MISSING, _default, field_row, public_fields, rows

__all__ = ["markdown", "table", "fmt_default", "presets"]


def fmt_default(v) -> str:
    """A default as the command line writes it."""
    if v == MISSING:
        return "(required)"
    if isinstance(v, str) and v.startswith("${oc.select:"):
        path, _, fallback = v[len("${oc.select:"):-1].partition(",")
        return f"{fallback} (or {path})"
    if isinstance(v, str) and v.startswith("${"):
        return f"{v[2:-1]} (interpolated)"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(fmt_default(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {fmt_default(x)}" for k, x in v.items()) + "}" if v else "{}"
    return str(v)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def table(schema, prefix: str = "", groups: dict | None = None) -> list[str]:
    """Markdown rows ``| key | type | default | meaning |`` of ``schema``; nested groups named in
    ``groups`` ({field: "see ..."}) are one row pointing there instead of their keys."""
    groups = groups or {}
    lines = ["| key | type | default | meaning |", "|---|---|---|---|"]
    hints = typing.get_type_hints(schema)
    for f in public_fields(schema):
        tp = hints.get(f.name)
        if f.name in groups:
            lines.append(f"| `{prefix}{f.name}` | group | | {groups[f.name]} |")
            continue
        nested = isinstance(tp, type) and dataclasses.is_dataclass(tp)
        for key, kind, default, meaning in (rows(tp, f"{prefix}{f.name}.", _default(f)) if nested
                                            else [field_row(f, tp, prefix)]):
            lines.append(f"| `{key}` | {kind} | `{_cell(fmt_default(default))}` | {_cell(meaning)} |")
    return lines


def presets(conf: Path) -> list[tuple[str, str]]:
    """(name, first comment line) of every ``conf/preset/*.yaml``."""
    out = []
    for p in sorted((conf / "preset").glob("*.yaml")):
        lines = [ln[1:].strip() for ln in p.read_text().splitlines() if ln.startswith("#") and "@package" not in ln]
        out.append((p.stem, lines[0] if lines else ""))
    return out


def _doc(schema) -> str:
    return " ".join((schema.__doc__ or "").split())


def markdown() -> str:
    """The whole page."""
    from gpsexp.paths import conf_dir
    from gpsexp.schema import ALGOS, PRIORS, Config, PolicyConfig, TaskConfig

    conf = conf_dir()
    tasks = sorted(p.stem for p in (conf / "task").glob("*.yaml"))
    out = ["# Configuration reference", "",
           "Generated from the schema (`gpsexp/schema/`) by `python -m gpsexp.schema.docs > docs/configuration.md`; "
           "`tests/test_docs.py` fails when this page and the schema differ.", "",
           "`conf/config.yaml` composes the schema's top level with three groups, `task=`, `algo=` and `prior=`, "
           "and `+preset=` adds one line of a figure. Every key is set on the command line as `key=value` "
           "(`algo.kl_step=0.5`, `algo.policy.hidden=[64]`); Hydra refuses a key the schema does not have "
           "and a value of the wrong type, and the range checks (`gpsexp/checks.py`) refuse the rest, each "
           "in one line that names the full key. From Python, `hydra.utils.instantiate` builds an "
           "algorithm from its dataclass with the same defaults: `instantiate(GPSConfig(alpha=0.1), task=task, "
           "prior=GMMPriorConfig(), samples=5, rng=np.random.default_rng(0))`.", "",
           "## Top level", "", *table(Config, groups={
               "task": "`task=` (below)", "algo": "`algo=` (below)", "prior": "`prior=` (below)"}), "",
           "## `task=`", "",
           f"Options: {', '.join(f'`{t}`' for t in tasks)} (`conf/task/*.yaml`: what the task is; the "
           "defaults of everything else below).", "", *table(TaskConfig, "task."), "",
           "## `algo=`", "",
           f"Options: {', '.join(f'`{a}`' for a in ALGOS)}. The network's keys (`algo.policy`, `algo.network`) "
           "are listed once, [below](#the-network-algopolicy-algonetwork).", ""]
    for name, sch in ALGOS.items():
        out += [f"### `algo={name}`", "", _doc(sch), "",
                *table(sch, "algo.", groups={"policy": "the network: [below](#the-network-algopolicy-algonetwork)",
                                             "network": "the network: [below](#the-network-algopolicy-algonetwork)"}),
                ""]
    out += ["### The network (`algo.policy`, `algo.network`)", "", _doc(PolicyConfig), "",
            *table(PolicyConfig, "algo.policy."), "", "## `prior=`", "",
            f"Options: {', '.join(f'`{p}`' for p in PRIORS)}.", ""]
    for name, sch in PRIORS.items():
        out += [f"### `prior={name}`", "", _doc(sch), "", *table(sch, "prior."), ""]
    out += ["## `+preset=`", "", "`conf/preset/*.yaml`: one line of Figure 1 or 2 (its values over the groups'):",
            "", "| preset | what it is |", "|---|---|"]
    out += [f"| `{name}` | {_cell(text)} |" for name, text in presets(conf)]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
