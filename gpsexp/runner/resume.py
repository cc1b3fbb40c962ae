"""Resume and checkpoints: the config's identity, the resume state's slots, finding and restoring a run."""
from __future__ import annotations

import hashlib
import json
import shlex
import sys

from gpsexp import checkpoint, tracking
from gpsexp.config import ConfigError
from gpsexp.runner.common import ResumeError, STATE_SLOTS, HASH_EXCLUDE, STATE_FORMAT, one_line
from gpsexp.runner.context import hydra_cfg, in_multirun, override_key, prog_name


# Keys added after runs existed, left out of the hash while they have the value that reproduces
# the behaviour from before they existed: a run launched before is still found by resume=true.
# A key is its path in the resolved config.
HASH_NEUTRAL = {("prior", "stride"): 1, ("algo", "augment_stride"): 1, ("algo", "inner_iterations"): 1, ("algo", "relative_lambda"): False,
                 ("algo", "sample_on_policy"): False,
                 ("algo", "lg_step_schedule"): [1e-4, 1e-3, 1e-2, 1e-2],
                 ("algo", "policy", "optimizer"): "lbfgs", ("algo", "policy", "normalization"): "frozen",
                 ("algo", "policy", "lr"): 1e-3, ("algo", "policy", "weight_decay"): 0.0,
                 ("algo", "policy", "steps"): 2000, ("algo", "policy", "init_steps"): 4000,
                 ("algo", "clip_targets"): False, ("algo", "keep_best"): False, ("algo", "shared_step"): False,
                 ("algo", "ent_reg_schedule"): None, ("algo", "dart"): {"scale": 0.0, "samples": 0, "iterations": 3},
                 ("algo", "dagger"): {"samples": 0, "iterations": 3, "label": "clock"},
                 ("algo", "perturb"): {"copies": 0, "scale": 1.0}}
# Keys whose whole effect is already in other resolved keys (a task's defaults for the prior's
# keys and for a preset's samples: the prior group and the preset interpolate them; a schedule's
# length: the iterations), or that only change what the console says (a metric's success and
# stall margin), left out of the hash.
HASH_DERIVED = (("task", "prior_defaults"), ("task", "samples_defaults"), ("algo", "schedule_iterations"),
                 ("task", "metric", "success"), ("task", "metric", "stall_margin"))


def without_keys(d: dict, path: tuple, value=None, only_if: bool = False) -> dict:
    """d without the key at ``path`` (copies along the path; unchanged if it is not there, or,
    with only_if, if its value is not ``value``)."""
    head, *rest = path
    if not isinstance(d, dict) or head not in d:
        return d
    if rest:
        sub = without_keys(d[head], tuple(rest), value, only_if)
        return d if sub is d[head] else {**d, head: sub}
    if only_if and d[head] != value:
        return d
    return {k: v for k, v in d.items() if k != head}


def config_hash(resolved: dict, neutral: bool = True) -> str:
    """Identity of an experiment for resume=true: the config without run-control keys and the
    ``HASH_DERIVED`` keys (and, with ``neutral``, without the ``HASH_NEUTRAL`` keys at their
    neutral value)."""
    core = {k: v for k, v in resolved.items() if k not in HASH_EXCLUDE}
    for path in HASH_DERIVED:
        core = without_keys(core, path)
    for path, value in (HASH_NEUTRAL.items() if neutral else ()):
        core = without_keys(core, path, value, only_if=True)
    return hashlib.sha1(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()[:16]


def config_hashes(resolved: dict) -> tuple[str, ...]:
    """The hashes a launch of this config may carry: ``config_hash`` first, then the one with the
    neutral keys kept (tagged by gpsexp 4d10722 and earlier commits that had prior.stride)."""
    h = (config_hash(resolved), config_hash(resolved, neutral=False))
    return h[:1] if h[0] == h[1] else h


def resume_command(overrides: list[str] | None = None, config_dir: str | None = None,
                   config_name: str | None = None) -> str:
    """The command line that continues this job: the same overrides with resume=true."""
    head = [prog_name()]
    if config_name and config_name != "config":
        if config_dir:
            head += ["--config-dir", shlex.quote(config_dir)]
        head += ["--config-name", shlex.quote(config_name)]
    keep = [shlex.quote(o) for o in (overrides or []) if override_key(o) != "resume"]
    return " ".join(head + keep + ["resume=true"])


def resume_hint(parent_id: str) -> str:
    hc = hydra_cfg()
    if hc is None:
        return f"continue with the same config and resume={parent_id}"
    if in_multirun():  # the whole sweep: finished jobs are skipped, this one resumes
        args = [shlex.quote(a) for a in sys.argv[1:] if override_key(a) != "resume"]
        return "continue the sweep with: " + " ".join([prog_name()] + args + ["resume=true"])
    config_dir = None
    try:
        for src in hc.runtime.config_sources:
            if src.provider == "command-line":
                config_dir = str(src.path).removeprefix("file://")
    except Exception:
        pass
    return "continue with: " + resume_command(list(hc.overrides.task), config_dir, hc.job.config_name)


def state_bytes(algo_state: dict, rows: list[dict]) -> bytes:
    return checkpoint.dumps({"format": STATE_FORMAT, "iteration": len(rows), "algo": algo_state,
                             "rows": rows}, deflate=False)  # rewritten every iteration: no deflate


def _read_state(blob: bytes) -> dict:
    st = checkpoint.loads(blob)
    if (not isinstance(st, dict) or st.get("format") != STATE_FORMAT or not isinstance(st.get("rows"), list)
            or not isinstance(st.get("algo"), dict) or st.get("iteration") != len(st["rows"])):
        raise checkpoint.CheckpointError("a gpsexp checkpoint, but not a run state")
    return st


def restore(rlog: tracking.RunLog, algo) -> tuple[list[dict], str]:
    """Load the newest readable state slot into ``algo``; returns (rows, slot). ResumeError when
    the checkpoints cannot cover the steps MLflow already has (never a silent restart)."""
    try:
        logged = rlog.history("samples")
    except Exception as exc:
        raise ResumeError(f"cannot read its logged steps ({one_line(exc)})") from None
    best, slot, problems = None, None, []
    for name in STATE_SLOTS:
        try:
            blob = rlog.download(name)
        except tracking.TrackingError as exc:
            raise ResumeError(f"cannot download {name} ({exc})") from None
        if blob is None:
            problems.append(f"{name} missing")
            continue
        try:
            st = _read_state(blob)
        except checkpoint.CheckpointError as exc:
            problems.append(f"{name}: {exc}")
            continue
        if best is None or len(st["rows"]) > len(best["rows"]):
            best, slot = st, name
    last_logged = max(logged, default=0)
    if best is None:
        if logged:
            raise ResumeError(f"no readable checkpoint ({'; '.join(problems)}) but MLflow has steps up to "
                              f"{last_logged}; not restarting it at iteration 1")
        return [], ""  # killed before its first checkpoint and first metrics: nothing to lose
    if last_logged > len(best["rows"]):
        raise ResumeError(f"its newest readable checkpoint ({slot}) ends at iteration {len(best['rows'])} "
                          f"but MLflow has steps up to {last_logged} ({'; '.join(problems) or 'no other slot'})")
    algo.load_state_dict(best["algo"])
    return list(best["rows"]), slot


def sync_history(rlog: tracking.RunLog, rows: list) -> int:
    """Log checkpointed iterations missing from MLflow (killed between checkpoint and log)."""
    logged = rlog.history("samples")
    missing = [it for it in range(1, len(rows) + 1) if it not in logged]
    for it in missing:
        rlog.metrics(rows[it - 1], step=it)
    return len(missing)


# -- the launch (runs in the launching process) ----------------------------------------------
def find_resumable(client, exp_id: str, resume, chashes):
    """The parent run to resume: by id, or the latest parent tagged with one of the config's hashes
    (``config_hashes``; None: there is none).
    A FINISHED one is not run again (the caller skips it): a sweep started again with resume=true
    skips its finished jobs and resumes the interrupted one."""
    if isinstance(resume, str) and resume.lower() not in ("true", "latest"):
        try:
            run = client.get_run(resume)
        except Exception:
            raise ConfigError(f"resume={resume!r}: no such MLflow run") from None
        if run.data.tags.get("gpsexp.role") != "parent":
            raise ConfigError(f"resume={resume!r} is a seed run; give its parent run id")
        return run
    found = []
    for h in chashes:
        found += client.search_runs([exp_id], filter_string=f"tags.`gpsexp.config_hash` = '{h}' and "
                                    f"tags.`gpsexp.role` = 'parent'", order_by=["attributes.start_time DESC"],
                                    max_results=1)
    return max(found, key=lambda r: r.info.start_time) if found else None


def child_runs(client, exp_id: str, parent_id: str) -> dict:
    runs = client.search_runs([exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)
    return {int(r.data.tags["seed"]): r.info.run_id for r in runs if "seed" in r.data.tags}
