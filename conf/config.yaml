# gpsexp: one experiment = one task x one algorithm x one prior, several seeds.
# Override anything on the command line: gpsexp task=peg2d algo=lqr prior=gmm samples=5 seeds=3
# Every key, its type and default: docs/configuration.md (the schema, gpsexp/schema/; the algo=
# and prior= options are its dataclasses, task= and +preset= are the YAML files here).
defaults:
  - config_schema
  - task: peg2d
  - algo: lqr
  - prior: gmm
  - _self_

hydra:
  run:
    dir: ${output_root}/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: ${output_root}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    mlflow_store:
      _target_: gpsexp.tracking.StoreInitCallback
    summary:  # one table over all jobs at the end of a multirun
      _target_: gpsexp.runner.MultirunSummary
  job_logging:  # progress lines plain on the console, time-stamped in <run dir>/gpsexp.log
    formatters:
      plain:
        format: '%(message)s'
      stamped:
        format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
    handlers:
      console:
        formatter: plain
      file:
        formatter: stamped
    # third-party loggers are quieted in one place: gpsexp.runner.common.QUIET_LOGGERS
  job:
    name: gpsexp
    chdir: false
  help:
    header: |-
      gpsexp: guided policy search under unknown dynamics (Levine & Abbeel, NIPS 2014).
        gpsexp task=peg2d algo=lqr prior=gmm samples=5 seeds=3 iterations=20
        gpsexp -m --config-dir sweeps --config-name figure1     # the Figure 1 grid
      Results go to MLflow (default sqlite:///outputs/mlflow.db; browse with mlflow ui).
    footer: |-
      Every key with its type, default and meaning: docs/configuration.md. The other commands:
      gpsexp-eval --help, gpsexp-report --help, gpsexp-demo --help.
