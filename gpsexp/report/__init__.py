"""Figures 1 and 2 of the paper, per-task curves and tables from MLflow runs.

    gpsexp-report [--figure 1|2|tasks|tuning|all ...] [--experiment gpsexp] [--task peg2d ...]
                  [--run PARENT_ID ...] [--out outputs/figures] [--tracking-uri URI | --output-root outputs]
                  [--yscale auto|log|linear] [--threshold [TASK:]METRIC=VALUE ...] [--no-log]

Writes into ``--out`` (``--figure all``, the default, writes all of these):

* ``--figure 1``: ``figure1.png``/``.pdf``, four panels as in the paper's Figure 1 (2D insertion
  peg2d, 3D insertion peg3d, octopus arm octopus, swimming swimmer): the samples' task metric
  (``target_distance`` / ``distance_travelled``) against cumulative samples, one line per method
  configuration, iLQG (true model) as a black horizontal line at its final value, the peg length
  0.5 dotted on the peg panels (above it no insertion is possible), and under each panel a strip
  of our method's renders (algo=lqr, GMM launch first, its first used seed,
  ``renders/<first label>/iter_XXXX.png`` at up to STRIP_IMAGES iterations; a note when the run
  logged none). Table ``figure1_table.csv`` (one row per curve, column ``panel``) and
  ``figure1_table.md`` (one table per panel).
* ``--figure 2``: ``figure2.png``/``.pdf``, panels 2D insertion peg2d_holes, 3D insertion
  peg3d_holes, swimming swimmer, walking walker: the noise-free network policy on the training
  conditions (``policy_<metric>``, solid) and the test conditions (``test_<metric>``, dashed), the
  same quantity for GPS/MDGPS (base.policy_metrics) and the rwr_nn/cem_nn baselines (episodic). On
  the walker the metric is its ``distance_travelled`` (type upright_displacement: a rollout that
  fell counts 0 m); the table adds the final ``policy_fall_fraction``. Tables
  ``figure2_table.csv`` / ``.md`` with the test columns prefixed ``test_``.
* ``--figure tasks``: per task ``<task>.png`` (every configuration; test-condition curves dashed)
  and ``summary.csv`` (one row per curve).
* ``--figure tuning`` (not part of ``all``): ``tuning_table.csv`` (one row per launch) and
  ``tuning_table.md`` (one line per study) of the Optuna studies of ``sweeps/tune_*.yaml``
  (launches tagged ``sweep=tune``; :mod:`gpsexp.tuning`).

Unless ``--no-log``, the files are then logged as artifacts of one new run in the experiment, run
name ``report``, tag ``gpsexp.role=report``, the arguments as params. Report runs are never
launches (launches are built from seed runs only).

Which runs go into which figure (``in_figure``): a launch is in Figure N when its task is one of
the figure's panels and, if its runs carry the tag ``figure`` (a sweep sets it with
``+tags.figure=1``; the runner copies ``tags:`` to every run), N is in that comma list ("1", "2",
"1,2"; any other value, e.g. "none", keeps it out of both figures); without the tag, when its
method is one of the figure's: Figure 1 lqr, reps, reps_pseudo, rwr, cem, pilco, ilqg; Figure 2
gps, mdgps, rwr_nn, cem_nn, reps_nn. The method is the ``algo`` tag, except algo=reps|rwr|cem
with ``algo.policy=nn``, which is ``<algo>_nn``. So GPS runs on a Figure 1 task (e.g. peg2d) are in
neither figure, and swimmer runs go to Figure 1 or 2 by method. A Figure 2 launch that logs no
``policy_<metric>``/``test_<metric>`` is left out with a note.

A *configuration* is (task, method, prior, prior window, samples per iteration, pseudo-samples,
tag ``variant``); the prior and window count only for methods that use the dynamics prior
(PRIOR_ALGOS: lqr, gps, mdgps, reps_pseudo), and iLQG draws no samples. Legends name method,
prior (only those methods) and samples, e.g. "ours (lqr), GMM, 5 samples (3 seeds)", "REPS (20 +
500), GMM (3 seeds)", "RWR, 20 samples (3 seeds)", "iLQG (true model), 3 seeds".

Which runs a curve uses (the rules, in order):

1. A *launch* is one parent run and its seed runs (tag ``mlflow.parentRunId``). A curve uses the
   seed runs of exactly one launch, and of those only the FINISHED ones that logged the task
   metric; the legend says ``(2/3 seeds)`` when seeds are unfinished, failed or missing (the total
   is the parent's ``seeds`` param), ``(3 seeds)`` when all finished.
2. Seeds are aligned by MLflow ``step`` (the iteration), not by list position: the curve has the
   steps that every used seed logged (``samples`` and the metric); a value a seed lacks at such a
   step is left out of the mean (NaN-aware).
3. When a configuration was launched several times, the launch drawn is the one with the most used
   seeds, then the most aligned iterations, then the latest start (among the launches in the
   figure, for Figures 1 and 2); ``--run PARENT_ID`` (repeatable) draws that launch for its
   configuration instead. The parent run id of each curve is printed and written to the tables
   (``parent_run``).
4. Line: arithmetic mean over the used seeds; band: min-max over the used seeds (written in the
   figure). One colour per configuration (``PALETTE``); in Figure 1 a launch tagged ``variant``
   (e.g. ``tuned``, sweeps/figure1_tuned.py) whose configuration without the variant is drawn
   too takes that colour with a dash-dot line. The y axis is logarithmic when the metric is minimized towards 0 (a distance to a
   target) and the mean curves span more than ``LOG_DECADES`` decades; distances travelled stay
   linear; ``--yscale`` forces either.

The tables per curve: final metric mean and std over seeds (each seed's value at the last aligned
step; population std, ddof=0, as the parent runs' ``*_std``), samples at which the mean curve first
reaches the success threshold (``THRESHOLDS``; per seed: how many reach it), on peg panels the
samples at which the mean curve first gets below the peg length 0.5, and the wall time per
iteration (``time/iteration_s``; older runs logged ``time_iteration_s``: either is read).
``summary.csv`` also has the best mean, the range of the seeds' samples to the threshold, the
sampling / fitting / optimization times and how many launches of the configuration exist.

The store is read, and written only for the report run at the end: a SQLite file that does not
exist, a directory that is no MLflow store, an unreachable server, an unknown experiment, task or
``--run`` id, or a requested figure without runs give one line ``gpsexp-report: error: ...`` and
exit code 2, and no file or run is created.
"""

from gpsexp.report.common import (
    BAND_NOTE, FIGURES, LOG_DECADES, METHOD_NAMES, PEG_LENGTH, PEG_TASKS, PRIOR_ALGOS, PaperFigure,
    ReportError, STRIP_IMAGES, THRESHOLDS, _METHOD_ORDER, _METRICS, _TIMES, _YLABELS,
)  # noqa: F401
from gpsexp.report.store import _client_and_experiment, _local_path, _what_exists, check_store  # noqa: F401
from gpsexp.report.launches import (
    Curve, Launch, _config_text, _curve_keys, _history, _int, _keys_to_load, _load_curve, align,
    choose_launch, collect, curve_label, curves_of, forced_launches, load_launches, method_of,
    open_launches, prior_text, seeds_text, variant_of, variant_text,
)  # noqa: F401
from gpsexp.report.figures import (  # noqa: F401
    fetch_animation, ours_for_animation,
    PALETTE, VARIANT_STYLE, _base_key, _colors, _draw_panel, _draw_strip, _final, _key, _order,
    _sweep_note, _ylabel, drawable, fetch_renders, figure, figure_curves, figure_data, in_figure,
    legend_columns, not_drawn, ours_for_strip, panel_keys, paper_figure, paper_label, use_log_scale,
)  # noqa: F401
from gpsexp.report.tables import (
    _first_below, _first_reach, _g, _pm, figure_markdown, figure_rows, log_report_run, summary_rows,
    threshold_for,
)  # noqa: F401
from gpsexp.report.cli import _figures_arg, _threshold_arg, _without_userinfo, main  # noqa: F401

__all__ = ["ReportError", "THRESHOLDS", "LOG_DECADES", "Launch", "Curve", "check_store", "load_launches",
           "choose_launch", "align", "collect", "curve_label", "use_log_scale", "figure", "summary_rows",
           "main", "PRIOR_ALGOS", "FIGURES", "PaperFigure", "PEG_LENGTH", "method_of", "open_launches",
           "forced_launches", "curves_of", "in_figure", "figure_data", "figure_curves", "paper_label", "paper_figure",
           "ours_for_strip", "fetch_renders", "figure_rows", "figure_markdown", "not_drawn", "log_report_run"]

