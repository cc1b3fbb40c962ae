"""The ``gpsexp`` command: a Hydra app over ``conf/`` (design.md section 6).

    gpsexp task=peg2d algo=lqr prior=gmm samples=5 seeds=3 iterations=20
    gpsexp -m task=peg2d,peg3d algo=lqr prior=gmm,none        # a Hydra multirun sweep

Before Hydra starts, every combination of the overrides is composed and validated, so a bad
value (unknown task, non-positive sample count, misspelled key, unreachable tracking URI) stops
before any work with one line: ``gpsexp: error: <what is wrong and what is allowed>``.
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from gpsexp.checks import one_line  # noqa: E402
from gpsexp.config import ConfigError, check_overrides  # noqa: E402
from gpsexp.paths import conf_dir  # noqa: E402
from gpsexp.tracking import TrackingError, check_reachable, resolve_uri  # noqa: E402

_CONF = str(conf_dir())


@hydra.main(config_path=_CONF, config_name="config", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> float | None:
    """One launch (all seeds of cfg). Returns ``runner.objective`` of its seeds, the value a
    Hydra sweeper that optimizes (the Optuna sweeper of sweeps/tune_*.yaml) minimizes."""
    from mlflow.exceptions import MlflowException

    from gpsexp import runner

    # In a multirun one job's refusal or failed seed must not stop the other jobs: it is printed
    # (and in the runs), the multirun summary lists it, and the exit code is 1 at the end.
    multirun = runner.context.in_multirun()
    try:
        results = runner.run(cfg)
    except MlflowException as exc:  # e.g. a tracking server that refuses the credentials (401/403)
        print(f"gpsexp: error: the MLflow tracking store refused a request: {one_line(exc, 300)}",
              file=sys.stderr)
        sys.exit(2)
    except (ConfigError, TrackingError) as exc:
        if multirun and isinstance(exc, ConfigError):
            label = runner.context.job_label()
            print(f"gpsexp: error: [{label}] {exc}" if label else f"gpsexp: error: {exc}", file=sys.stderr)
            runner.summary.write_job_error(str(exc))
            return float("inf")
        print(f"gpsexp: error: {exc}", file=sys.stderr)
        sys.exit(2)
    if any(r.status != "FINISHED" for r in results) and not multirun:
        sys.exit(1)
    return runner.objective(results)


def _split(argv: list[str]) -> tuple[list[str], bool]:
    multirun = any(a in ("-m", "--multirun") for a in argv)
    overrides = [a for a in argv if not a.startswith("-") and "=" in a or a.startswith("~")]
    return overrides, multirun


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    informational = any(a in ("-h", "--help", "--hydra-help", "-c", "--cfg", "-i", "--info", "--version",
                              "--shell-completion", "-sc") for a in argv)
    # With another primary config (--config-name/--config-dir, e.g. the sweeps/ grids) the same
    # checks run inside each job instead, before it does any work.
    own_config = any(a.startswith(("--config-name", "--config-dir", "-cn", "-cd")) for a in argv)
    if not informational and not own_config:
        overrides, multirun = _split(argv)
        try:
            uris = {resolve_uri(c.get("tracking_uri"), c.get("output_root", "outputs"))
                    for c in check_overrides(overrides, multirun)}
            for uri in sorted(uris):
                check_reachable(uri)
        except (ConfigError, TrackingError) as exc:
            print(f"gpsexp: error: {exc}", file=sys.stderr)
            sys.exit(2)
    sys.argv = [sys.argv[0]] + argv
    _hydra_main()  # a multirun with a failed job exits 1 from its summary (runner.summary.MultirunSummary)


if __name__ == "__main__":
    main()
