"""Drawing: one task's figure, the paper's Figures 1 and 2 with their render strips."""
from __future__ import annotations

import math
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np

from gpsexp.report.common import (
    BAND_NOTE, FIGURES, LOG_DECADES, METHOD_NAMES, PEG_LENGTH, PEG_TASKS, PaperFigure, STRIP_IMAGES,
    _METHOD_ORDER, _YLABELS,
)
from gpsexp.report.launches import (
    Curve, Launch, _config_text, _int, curves_of, forced_launches, open_launches, prior_text,
    seeds_text, variant_text,
)


# -- figure ---------------------------------------------------------------------------------------
def use_log_scale(means: list[np.ndarray], goal: str, mode: str = "auto") -> bool:
    """Log y axis? mode "log"/"linear" force it; "auto": a metric minimized towards 0 whose mean
    curves are all positive and span more than LOG_DECADES decades (max/min > 10**LOG_DECADES)."""
    if mode not in ("auto", "log", "linear"):
        raise ValueError(f"yscale {mode!r}; allowed: auto, log, linear")
    if mode != "auto":
        return mode == "log"
    v = np.concatenate([np.ravel(m) for m in means]) if means else np.zeros(0)
    v = v[np.isfinite(v)]
    if goal != "min" or v.size == 0 or v.min() <= 0:
        return False
    return math.log10(v.max() / v.min()) > LOG_DECADES


def figure(task: str, curves: list[Curve], yscale: str = "auto"):
    """The task's figure (matplotlib Figure, not shown or saved): per curve the mean over seeds
    (solid; test conditions dashed) and the min-max band over seeds, against cumulative samples."""
    from matplotlib.figure import Figure

    metric = curves[0].launch.metric
    goal = curves[0].launch.goal
    algos = {c.launch.algo for c in curves}
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.add_subplot()
    means = []
    for c in sorted(curves, key=lambda c: (c.launch.algo, c.launch.prior, c.launch.window or 0, c.launch.samples)):
        label = c.label(with_algo=len(algos) > 1)
        x = c.samples
        for key, style, suffix in ((metric, "-", ""), (f"test_{metric}", "--", ", test conditions")):
            if key not in c.values:
                continue
            v = c.values[key]
            ok = np.isfinite(v).any(axis=0)
            m = np.nanmean(v[:, ok], axis=0)
            line, = ax.plot(x[ok], m, style, label=label + suffix)
            ax.fill_between(x[ok], np.nanmin(v[:, ok], axis=0), np.nanmax(v[:, ok], axis=0),
                            color=line.get_color(), alpha=0.15, linewidth=0)
            means.append(m)
    log = use_log_scale(means, goal, yscale)
    if log:
        ax.set_yscale("log")
    elif metric == "target_distance" and all(np.nanmin(m) >= 0 for m in means):
        ax.set_ylim(bottom=0)
    ax.set_xlabel("samples (rollouts)")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(task if len(algos) > 1 else f"{task} ({next(iter(algos))})")
    ax.grid(alpha=0.3, which="both" if log else "major")
    ax.legend(fontsize=8, title=BAND_NOTE, title_fontsize=7)
    fig.tight_layout()
    return fig


# -- the paper's figures ----------------------------------------------------------------------
def in_figure(la: Launch, fig: PaperFigure) -> bool:
    """Does the launch belong in the paper figure? Its task must be one of the figure's panels;
    then a run tag ``figure`` decides when set (a comma list of figure numbers: "1", "2", "1,2";
    anything else, e.g. "none", keeps the run out of both figures), else the method must be one
    of the figure's (FIGURES[...].methods)."""
    if la.task not in fig.tasks:
        return False
    if la.figure_tag is not None:
        return fig.number in {x.strip() for x in str(la.figure_tag).split(",")}
    return la.method in fig.methods


def drawable(fig: PaperFigure, data: dict[str, list[Curve]], log=print) -> dict[str, list[Curve]]:
    """The curves of data that log what the figure draws (panel_keys); a note for each other."""
    out = {}
    for task, curves in data.items():
        keep = []
        for c in curves:
            keys = [k for k, _ in panel_keys(fig, c.launch.metric)]
            if any(k in c.values and np.isfinite(c.values[k]).any() for k in keys):
                keep.append(c)
            else:
                log(f"Figure {fig.number}, {task}: skipped {paper_label(c)} (parent run {c.launch.parent_run}): "
                    f"it logged none of {', '.join(keys)}")
        if keep:
            out[task] = keep
    return out


def figure_data(uri: str, experiment: str, number: str, tasks: list[str] | None = None,
                runs: list[str] | None = None, log=print):
    """(client, {task: [Curve]}) of paper figure `number` from the store (read only): the launches
    in_figure, per configuration the chosen one (or the --run one), those that log what the
    figure draws; {} when none."""
    client, exp, launches = open_launches(uri, experiment, tasks)
    forced = forced_launches(launches, runs, f" in experiment {experiment!r} at {uri}", tasks)
    return client, figure_curves(client, launches, forced, number, log)


def not_drawn(launches: list[Launch], fig: PaperFigure) -> dict[str, list[str]]:
    """{task: [line]}: the configurations of the paper figure (in_figure: its panels' tasks) none of
    whose launches has a finished seed, so they are in neither the figure nor its table: each with
    its seed runs' statuses and the first one's error (tag ``gpsexp.error``), e.g. every seed of
    ours without a prior on the walker at 20 samples failed (its fitted dynamics diverge)."""
    by_config: dict = defaultdict(list)
    for la in launches:
        if in_figure(la, fig):
            by_config[la.config].append(la)
    out: dict = defaultdict(list)
    for cfg, group in sorted(by_config.items(), key=lambda kv: tuple(map(str, kv[0]))):
        if any(la.used for la in group):
            continue
        runs = [r for la in group for r in la.seed_runs]
        counts = defaultdict(int)
        for r in runs:
            counts[r.info.status] += 1
        status = ", ".join(f"{n} {st}" for st, n in sorted(counts.items())) or "no seed runs"
        error = next((r.data.tags.get("gpsexp.error") for r in runs if r.data.tags.get("gpsexp.error")), None)
        out[cfg[0]].append(f"{_config_text(cfg)}: {len(group)} launch(es), seed runs {status}"
                           + (f"; first error: {error}" if error else ""))
    return dict(out)


def figure_curves(client, launches: list[Launch], forced: dict, number: str, log=print) -> dict[str, list[Curve]]:
    """{task: [Curve]} of paper figure `number` among these launches: those in_figure, per
    configuration the chosen (or forced) one, those that log what the figure draws."""
    fig = FIGURES[number]
    data = curves_of(client, [la for la in launches if in_figure(la, fig)], forced, log, prefix=f"Figure {number}, ")
    return drawable(fig, data, log)


def _order(c: Curve) -> tuple:
    la = c.launch
    m = _METHOD_ORDER.index(la.method) if la.method in _METHOD_ORDER else len(_METHOD_ORDER)
    return (m, la.method, la.prior != "gmm", la.prior, la.window or 0, la.samples, la.variant or "")


def paper_label(c: Curve) -> str:
    """The paper figures' legend: "ours (lqr), GMM, 5 samples (3 seeds)", "ours (GPS), no prior,
    20 samples (3 seeds)", "REPS, 100 samples (2/3 seeds)", "REPS (20 + 500), GMM (3 seeds)",
    "PILCO, 5 samples (1 seed)", "iLQG (true model), 3 seeds"; the prior only for PRIOR_ALGOS,
    the run tag ``variant`` in brackets."""
    la = c.launch
    seeds = seeds_text(c.seeds_used, la.seeds_total)
    if la.method == "reps_pseudo":
        parts = [f"REPS ({la.samples} + {la.pseudo})"]
    else:
        parts = [METHOD_NAMES.get(la.method, la.method)]
    if la.uses_prior:
        parts.append(prior_text(la.prior, la.window))
    if la.method not in ("ilqg", "reps_pseudo"):
        parts.append(f"{la.samples} samples")
    text = ", ".join(parts) + variant_text(la.variant)
    return f"{text}, {seeds}" if la.method == "ilqg" else f"{text} ({seeds})"


def _key(c: Curve) -> str:
    """A configuration's legend text without the seed count (one color per key in a figure)."""
    return paper_label(c).rsplit(" (", 1)[0] if c.launch.method != "ilqg" else "ilqg"


def _final(v: np.ndarray) -> np.ndarray:
    """Each seed's value at the last aligned step, (seeds,) (NaN where a seed did not log it)."""
    return v[:, -1] if v.size else np.zeros(0)


def panel_keys(fig: PaperFigure, metric: str) -> list[tuple[str, str]]:
    """[(metric key, linestyle)] a panel draws per curve: Figure 1 the samples' <metric>; Figure 2
    the noise-free policy on the training (solid) and test (dashed) conditions."""
    return [(f"policy_{metric}", "-"), (f"test_{metric}", "--")] if fig.policy else [(metric, "-")]


def _ylabel(task: str, metric: str) -> str:
    if task in PEG_TASKS:
        return _YLABELS["peg"]
    return _YLABELS.get(task, metric.replace("_", " "))


def ours_for_strip(curves: list[Curve]) -> Curve | None:
    """The curve whose renders the strip shows: algo=lqr, without a variant tag first, then GMM,
    then the fewest samples."""
    ours = [c for c in curves if c.launch.method == "lqr"]
    return min(ours, key=lambda c: (bool(c.launch.variant), c.launch.prior != "gmm", c.launch.samples,
                                    c.launch.parent_run)) if ours else None


def _iteration_artifacts(client, curve: Curve, root: str, ext: str, keep=lambda d: True):
    """(run id, seed, dirs, [(iteration, path)]) of the first used seed run's
    ``<root>/<dir>/iter_XXXX<ext>`` artifacts in the first of its directories that ``keep``
    accepts (sorted)."""
    la = curve.launch
    rid = la.used[0]
    seed = next((r.data.tags.get("seed", "?") for r in la.seed_runs if r.info.run_id == rid), "?")
    try:
        dirs = sorted(f.path for f in client.list_artifacts(rid, root) if f.is_dir and keep(f.path))
    except Exception:
        dirs = []
    files = []
    for d in dirs[:1]:
        for f in client.list_artifacts(rid, d):
            name = f.path.rsplit("/", 1)[-1]
            if name.startswith("iter_") and name.endswith(ext) and _int(name[5:-len(ext)]) is not None:
                files.append((int(name[5:-len(ext)]), f.path))
    return rid, seed, dirs, sorted(files)


def ours_for_animation(curves: list[Curve]) -> Curve | None:
    """The policy curve whose animation the report shows beside Figure 2's panel: ours (GPS, then
    MDGPS), without a variant tag first, then GMM, then the fewest samples."""
    ours = [c for c in curves if c.launch.method in ("gps", "mdgps")]
    return min(ours, key=lambda c: (bool(c.launch.variant), c.launch.method != "gps", c.launch.prior != "gmm",
                                    c.launch.samples, c.launch.parent_run)) if ours else None


def fetch_animation(client, curve: Curve, dst: Path) -> tuple[str, Path | None]:
    """The first used seed run's last ``animations/policy_<label>/iter_XXXX.gif`` (the first
    training condition's; logged with ``video_every``), downloaded into dst. Returns
    (description, local path), the path None when the run logged none."""
    rid, seed, dirs, files = _iteration_artifacts(client, curve, "animations", ".gif",
                                                  lambda d: d.rsplit("/", 1)[-1].startswith("policy_"))
    if not files:
        return f"no animation logged by seed {seed} (run {rid[:8]}; video_every=0?)", None
    it, path = max(files)
    local = Path(client.download_artifacts(rid, path, str(dst)))
    label = dirs[0].rsplit("/", 1)[-1].removeprefix("policy_")
    return f"{paper_label(curve).rsplit(' (', 1)[0]}, seed {seed}, {label}, iteration {it}", local


def fetch_renders(client, curve: Curve, dst: Path, n: int = STRIP_IMAGES) -> tuple[str, list]:
    """The first used seed run's ``renders/<label>/iter_XXXX.png`` artifacts (the first condition
    label), at up to n iterations evenly spaced over those logged (the first and the last
    included). Returns (description, [(iteration, image array (H, W, 3|4))]); [] when the run
    logged no renders (the description then says so)."""
    from matplotlib.image import imread

    rid, seed, dirs, files = _iteration_artifacts(client, curve, "renders", ".png")
    if not files:
        return f"no renders logged by seed {seed} (run {rid[:8]}; render_every=0?)", []
    pick = np.unique(np.round(np.linspace(0, len(files) - 1, min(n, len(files)))).astype(int))
    images = []
    for i in pick:
        it, path = files[i]
        local = client.download_artifacts(rid, path, str(dst))
        images.append((it, imread(local)))
    label = dirs[0].rsplit("/", 1)[-1]
    return f"last time step, {paper_label(curve).rsplit(' (', 1)[0]}, seed {seed}, {label}", images


def paper_figure(fig: PaperFigure, data: dict[str, list[Curve]], yscale: str = "auto",
                 strips: dict | None = None):
    """The paper figure (matplotlib Figure, not saved): a grid of its panels (2 x 2 for the
    paper's four; ``PaperFigure.only`` keeps fewer), each with its legend below it and, with
    ``strips`` ({task: (description, [(iteration, image)])}), a strip of renders under that.
    ``fig_out.panel_axes`` maps task -> the panel's Axes.

    Per curve: mean over seeds (line) and min-max band, against cumulative samples; iLQG (Figure 1)
    a black horizontal line at its final value (mean over seeds); peg panels a dotted line at the
    peg length 0.5 (above it no insertion); Figure 2 solid = training, dashed = test conditions."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    with_strip = strips is not None
    n_rows, n_cols = (len(fig.panels) + 1) // 2, min(len(fig.panels), 2)  # 2 x 2 for the paper's four
    width = max(6.5 * n_cols, 8.0)
    out = Figure(figsize=(width, (6.75 if with_strip else 5.25) * n_rows), layout="constrained")
    note = BAND_NOTE
    if fig.policy:
        note += "; solid: training conditions, dashed: test conditions (noise-free policy)"
    else:
        note += "; black: iLQG on the true model (final value, mean over seeds)"
    wrap = int(11 * width)  # characters per title line at fontsize 11 (143 on the 2-column figure)
    out.suptitle("\n".join(textwrap.wrap(f"{fig.title}{_sweep_note(data)}", wrap) + textwrap.wrap(note, wrap)),
                 fontsize=11)
    colors, shared = _colors([c for cs in data.values() for c in cs], share_variants=not fig.policy)
    out.panel_axes = {}
    subs = out.subfigures(n_rows, n_cols, hspace=0.03, wspace=0.03, squeeze=False)
    for sub, (task, title) in zip(subs.ravel(), fig.panels):
        ratios = [3.0, 1.15] + ([0.12, 1.2] if with_strip else [])
        gs = sub.add_gridspec(len(ratios), 1, height_ratios=ratios)
        ax = sub.add_subplot(gs[0])
        out.panel_axes[task] = ax
        handles = _draw_panel(ax, task, title, data.get(task, []), fig, colors, yscale, shared)
        lax = sub.add_subplot(gs[1])
        lax.axis("off")
        if fig.policy and handles:
            handles.append(Line2D([], [], color="0.3", ls="-", label="training conditions"))
            if any(ln.get_linestyle() == "--" for ln in ax.get_lines()):
                handles.append(Line2D([], [], color="0.3", ls="--", label="test conditions"))
        if handles:
            lax.legend(handles=handles, loc="upper center", ncol=legend_columns(handles, width / n_cols),
                       fontsize=7.5, frameon=False)
        if with_strip:
            _draw_strip(sub, gs[2], gs[3], strips.get(task))
    return out


def legend_columns(handles, panel_width: float, fontsize: float = 7.5) -> int:
    """Columns of a panel's legend: 2 where two columns of its longest label fit the panel's width
    (inches), else 1 (long labels, such as a tuned variant's "[default_heldout, kl_step 1]", in
    two columns would be wider than the panel: constrained layout would shrink the panel to make
    room, and the legend would run off the figure). A character is taken as half the font size
    wide, a column's handle and padding as 0.6 in."""
    longest = max((len(h.get_label()) for h in handles), default=0)
    return 2 if 2 * (0.5 * fontsize / 72 * longest + 0.6) <= panel_width else 1


def _sweep_note(data: dict[str, list[Curve]]) -> str:
    """" (sweep: figure1_budget; fewer seeds and iterations than the paper)" from the drawn
    launches' tag ``sweep`` (a budget variant ends in ``_budget``); "" without the tag."""
    sweeps = sorted({c.launch.sweep for cs in data.values() for c in cs if c.launch.sweep})
    if not sweeps:
        return ""
    budget = "; fewer seeds and iterations than the paper" if any(w.endswith("_budget") for w in sweeps) else ""
    return f" (sweep: {', '.join(sweeps)}{budget})"


# tab10, then tab20b's dark shades: 14 distinct colours before any repeats
PALETTE = [f"C{i}" for i in range(10)] + ["#393b79", "#637939", "#8c6d31", "#843c39"]
VARIANT_STYLE = "-."  # Figure 1: a variant (tag `variant`, e.g. tuned) in its base configuration's colour


def _base_key(c: Curve) -> str:
    """The colour key of the configuration a variant belongs to (its key without " [variant]")."""
    k = _key(c)
    return k.replace(variant_text(c.launch.variant), "") if c.launch.variant else k


def _colors(curves: list[Curve], share_variants: bool = True) -> tuple[dict, set]:
    """(colour per configuration key, the keys drawn in VARIANT_STYLE): PALETTE colours in _order;
    with ``share_variants`` (Figure 1; Figure 2's line styles already tell train from test) a
    variant takes the colour of its base configuration when that is drawn too (_order puts the
    base first), and is then drawn in VARIANT_STYLE."""
    colors: dict = {}
    shared: set = set()
    n = 0  # palette colours handed out (cycling past the end of PALETTE)
    for c in sorted(curves, key=_order):
        k, base = _key(c), _base_key(c)
        if k in colors or k == "ilqg":
            continue
        if share_variants and base != k and base in colors:
            colors[k] = colors[base]
            shared.add(k)
        else:
            colors[k] = PALETTE[n % len(PALETTE)]
            n += 1
    return colors, shared


def _draw_panel(ax, task: str, title: str, curves: list[Curve], fig: PaperFigure, colors: dict,
                yscale: str, shared: set = frozenset()) -> list:
    """Draw one panel (``shared``: the keys drawn in VARIANT_STYLE, from ``_colors``); returns the
    legend handles."""
    ax.set_title(f"{title} ({task})", fontsize=11)
    ax.set_xlabel("samples (rollouts)")
    if not curves:
        ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes, color="0.4")
        ax.set_xticks([])
        ax.set_yticks([])
        return []
    metric, goal = curves[0].launch.metric, curves[0].launch.goal
    ax.set_ylabel(_ylabel(task, metric) + ("\n(noise-free policy)" if fig.policy else ""))
    handles, means = [], []
    for c in sorted(curves, key=_order):
        la = c.launch
        if la.method == "ilqg" and not fig.policy:
            final = float(np.nanmean(_final(c.values[metric])))
            handles.append(ax.axhline(final, color="k", lw=1.8, label=paper_label(c), gid="ilqg", zorder=3))
            means.append(np.array([final]))
            continue
        color, x, first = colors[_key(c)], c.samples, True
        for key, style in panel_keys(fig, metric):
            v = c.values.get(key)
            if v is None or not np.isfinite(v).any():
                continue
            ok = np.isfinite(v).any(axis=0)
            m = np.nanmean(v[:, ok], axis=0)
            if _key(c) in shared:
                style = VARIANT_STYLE
            line, = ax.plot(x[ok], m, style, color=color, lw=1.6, label=paper_label(c) if first else "_nolegend_",
                            gid=f"{la.parent_run}:{key}")
            ax.fill_between(x[ok], np.nanmin(v[:, ok], axis=0), np.nanmax(v[:, ok], axis=0), color=color,
                            alpha=0.15, linewidth=0)
            means.append(m)
            if first:
                handles.append(line)
            first = False
    log = use_log_scale(means, goal, yscale)
    if log:
        ax.set_yscale("log")
    elif metric == "target_distance" and all(np.nanmin(m) >= 0 for m in means):
        ax.set_ylim(bottom=0)
    if task in PEG_TASKS:
        handles.append(ax.axhline(PEG_LENGTH, color="0.35", ls=":", lw=1.3, gid="peg_length",
                                  label=f"peg length {PEG_LENGTH:g}: no insertion above"))
    ax.grid(alpha=0.3, which="both" if log else "major")
    return handles


def _draw_strip(sub, head, spec, strip) -> None:
    """The renders under a panel: a line saying whose (in `head`), one image per iteration titled
    "iter k" (in `spec`); a note when there are none."""
    desc, images = strip if strip else ("no renders: no run of our method (algo=lqr) in this panel", [])
    hax = sub.add_subplot(head)
    hax.axis("off")
    hax.text(0.5, 0.5, desc if images else "", ha="center", va="center", fontsize=8, transform=hax.transAxes)
    if not images:
        ax = sub.add_subplot(spec)
        ax.axis("off")
        ax.text(0.5, 0.5, desc, ha="center", va="center", fontsize=8, color="0.4", transform=ax.transAxes)
        return
    gs = spec.subgridspec(1, len(images), wspace=0.04)
    for i, (it, img) in enumerate(images):
        ax = sub.add_subplot(gs[0, i])
        ax.imshow(img)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"iter {it}", fontsize=8)
