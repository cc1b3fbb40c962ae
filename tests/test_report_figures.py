"""gpsexp-report --figure 1|2: the paper's Figures 1 and 2, their tables, the render strips and the
report run.

The store is made here with MlflowClient: launches shaped like the runner's (parent + seed runs,
tags task/algo/prior/samples, flattened params, per-step metrics, renders/<label>/iter_XXXX.png
artifacts) whose metric values are known, so the drawn lines, bands, tables and strips are checked
against numbers computed independently here (numpy on the known seed values). The runner's own
runs are exercised in tests/test_report.py (its real-run store now also gets a report run)."""
from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient

from gpsexp import report

STEPS = 6


@pytest.fixture(autouse=True)
def _no_env_store(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def _png(value: int) -> bytes:
    """A 6 x 8 RGB PNG whose red channel is `value` everywhere (green 0, blue 255)."""
    from PIL import Image

    a = np.zeros((6, 8, 3), np.uint8)
    a[..., 0], a[..., 2] = value, 255
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def _launch(client, exp_id, tmp, task, algo, prior, samples, seeds, *, start=1000, params=None, tags=None,
            metric="target_distance", renders=None, conditions=1, animations=None):
    """A launch: seeds = [{key: [values per step 1..n]}, ...] (all FINISHED); `samples` is the tag
    (per condition), the cumulative `samples` metric is samples * conditions * step (0 for ilqg);
    renders = {iteration: red value} logged on seed 0 under renders/train0/."""
    t = {"task": task, "algo": algo, "prior": prior, "samples": str(samples), **(tags or {})}
    ps = {"seeds": str(len(seeds)), "task.metric.name": metric, "algo.name": algo, "prior.name": prior,
          "task.metric.type": "min_distance" if metric == "target_distance" else "displacement", **(params or {})}
    parent = client.create_run(exp_id, start_time=start, tags={**t, "gpsexp.role": "parent"})
    pid = parent.info.run_id
    client.log_batch(pid, params=[Param(k, v) for k, v in ps.items()])
    ids = []
    for seed, hist in enumerate(seeds):
        r = client.create_run(exp_id, start_time=start + 1 + seed, tags={
            **t, "seed": str(seed), "gpsexp.role": "seed", "mlflow.parentRunId": pid})
        rid = r.info.run_id
        n = len(next(iter(hist.values())))
        per = 0 if algo == "ilqg" else samples * conditions
        ms = [Metric("samples", per * s, 0, s) for s in range(1, n + 1)]
        ms += [Metric("time/iteration_s", 2.0 + seed, 0, s) for s in range(1, n + 1)]
        ms += [Metric(k, float(v), 0, s) for k, vs in hist.items() for s, v in enumerate(vs, 1) if v is not None]
        client.log_batch(rid, metrics=ms, params=[Param(k, v) for k, v in {**ps, "seed": str(seed)}.items()])
        if renders and seed == 0:
            for it, val in renders.items():
                d = tmp / f"{rid}_{it}"
                d.mkdir()
                (d / f"iter_{it:04d}.png").write_bytes(_png(val))
                client.log_artifact(rid, str(d / f"iter_{it:04d}.png"), "renders/train0")
        if animations and seed == 0:  # {iteration: bytes} under animations/policy_train0/
            for it, data in animations.items():
                d = tmp / f"{rid}_gif_{it}"
                d.mkdir()
                (d / f"iter_{it:04d}.gif").write_bytes(data)
                client.log_artifact(rid, str(d / f"iter_{it:04d}.gif"), "animations/policy_train0")
        client.set_terminated(rid, "FINISHED")
        ids.append(rid)
    client.set_terminated(pid, "FINISHED")
    return pid


def _decay(a, r, n=STEPS):
    return [a * r**s for s in range(n)]


# known values: peg2d, ours with the GMM (3 seeds), REPS (100), iLQG (2 seeds); peg2d_holes GPS
OURS = [_decay(0.6, 0.3), _decay(0.7, 0.35), _decay(0.65, 0.25)]
REPS = [[0.9, 0.8, 0.7, 0.6, 0.5, 0.45], [0.85, 0.7, 0.55, 0.45, 0.44, 0.43]]
ILQG = [[0.3, 0.1, 0.08], [0.4, 0.2, 0.06]]
GPS_TRAIN = [_decay(0.5, 0.4), _decay(0.55, 0.45)]
GPS_TEST = [_decay(0.6, 0.6), _decay(0.5, 0.7)]


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """Experiment 'paper': the Figure 1 and Figure 2 grids (partly), and traps: a GPS run on peg2d
    (a Figure 1 task), an lqr launch tagged figure=none, an lqr launch tagged figure=2, a REPS
    launch under another (unused) prior, algo=cem with algo.policy=nn. Experiment 'fig1only'."""
    tmp = tmp_path_factory.mktemp("paper")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    c = MlflowClient(uri)
    e = c.create_experiment("paper", artifact_location=(tmp / "art").as_uri())
    td, dt = "target_distance", "distance_travelled"
    ids = {}
    L = lambda *a, **k: _launch(c, e, tmp, *a, **k)  # noqa: E731
    # Figure 1, peg2d
    ids["ours"] = L("peg2d", "lqr", "gmm", 5, [{td: v} for v in OURS], params={"prior.window": "0"},
                    renders={i: 20 * i for i in range(1, 8)})
    ids["ours20"] = L("peg2d", "lqr", "none", 20, [{td: _decay(0.7, 0.6)}] * 2, params={"prior.window": "0"})
    ids["reps"] = L("peg2d", "reps", "gmm", 100, [{td: v} for v in REPS], start=3000)
    ids["reps_other_prior"] = L("peg2d", "reps", "none", 100, [{td: REPS[0][:3]}], start=2000)
    ids["reps_pseudo"] = L("peg2d", "reps_pseudo", "gmm", 20, [{td: _decay(0.8, 0.8)}],
                           params={"algo.pseudo_samples": "500"})
    ids["rwr"] = L("peg2d", "rwr", "gmm", 20, [{td: _decay(0.9, 0.95)}])
    ids["cem"] = L("peg2d", "cem", "none", 100, [{td: _decay(0.9, 0.9)}])
    ids["pilco"] = L("peg2d", "pilco", "gmm", 5, [{td: _decay(0.8, 0.7)}])
    ids["ilqg"] = L("peg2d", "ilqg", "gmm", 5, [{td: v} for v in ILQG])
    ids["gps_on_peg2d"] = L("peg2d", "gps", "gmm", 5, [{td: _decay(0.5, 0.5), f"policy_{td}": _decay(0.5, 0.5)}])
    ids["untagged_out"] = L("peg2d", "lqr", "gmm", 7, [{td: _decay(0.5, 0.5)}], tags={"figure": "none"})
    ids["peg3d"] = L("peg3d", "lqr", "gmm", 5, [{td: _decay(0.5, 0.4)}])
    ids["swim"] = L("swimmer", "lqr", "gmm", 5, [{dt: [0.1 * s**1.5 for s in range(STEPS)]}] * 2, metric=dt)
    ids["swim_fig2"] = L("swimmer", "lqr", "none", 20, [{dt: [0.1] * STEPS}], metric=dt, tags={"figure": "2"})
    # Figure 2
    ids["gps"] = L("peg2d_holes", "gps", "gmm", 5, [
        {td: _decay(0.4, 0.5), f"policy_{td}": a, f"test_{td}": b} for a, b in zip(GPS_TRAIN, GPS_TEST)],
        conditions=4)
    ids["mdgps"] = L("peg2d_holes", "mdgps", "none", 20, [
        {td: _decay(0.5, 0.6), f"policy_{td}": _decay(0.5, 0.6), f"test_{td}": _decay(0.6, 0.8)}], conditions=4)
    ids["rwr_nn"] = L("peg2d_holes", "rwr_nn", "gmm", 20, [
        {td: [0.7] * STEPS, f"policy_{td}": [0.65] * STEPS, f"test_{td}": [0.75] * STEPS}], conditions=4,
        params={"algo.policy": "nn"})
    ids["swim_gps"] = L("swimmer", "gps", "gmm", 5, [{dt: [0.5 * s for s in range(STEPS)],
                                                      f"policy_{dt}": [0.4 * s for s in range(STEPS)]}], metric=dt,
                        animations={2: b"GIF89a-iteration-2", 6: b"GIF89a-iteration-6"})
    ids["walk_gps"] = L("walker", "gps", "gmm", 5, [{dt: [3.0] * STEPS, f"policy_{dt}": [3.0, 3.5, 4.0, 4.2, 4.5, 4.8],
                                                     "policy_fall_fraction": [1, 0, 0, 0, 0, 0]}] * 2, metric=dt)
    ids["walk_cem"] = L("walker", "cem", "gmm", 40, [{dt: [1.0] * STEPS, f"policy_{dt}": [0.0, 0.5, 1.0, 0.0, 0.5, 1.0],
                                                      "policy_fall_fraction": [1, 1, 0, 1, 1, 0]}], metric=dt,
                        params={"algo.policy": "nn"})
    e2 = c.create_experiment("fig1only", artifact_location=(tmp / "art2").as_uri())
    _launch(c, e2, tmp, "peg2d", "lqr", "gmm", 5, [{td: OURS[0]}])
    return uri, ids, tmp


def _quiet(*_):
    pass


def _fig(uri, n, **kw):
    client, data = report.figure_data(uri, "paper", n, log=_quiet, **kw)
    return data


def _legend(ax):
    """The legend texts of a panel (drawn in the axes below the panel)."""
    sub = ax.get_figure(root=False)
    leg = [a.get_legend() for a in sub.axes if a.get_legend() is not None]
    return [t.get_text() for t in leg[0].get_texts()] if leg else []


def _line(ax, gid):
    ls = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(ls) == 1, (gid, [ln.get_gid() for ln in ax.get_lines()])
    return ls[0]


def _read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


# -- which runs go into which figure ------------------------------------------------------------
def test_figure_membership_rule(paper):
    uri, ids, _ = paper
    client, exp, launches = report.open_launches(uri, "paper")
    by_id = {la.parent_run: la for la in launches}
    f1, f2 = report.FIGURES["1"], report.FIGURES["2"]
    inside = {name: (report.in_figure(by_id[pid], f1), report.in_figure(by_id[pid], f2)) for name, pid in ids.items()}
    assert inside["ours"] == inside["reps"] == inside["ilqg"] == inside["swim"] == (True, False)
    assert inside["gps"] == inside["swim_gps"] == inside["walk_gps"] == inside["rwr_nn"] == (False, True)
    assert inside["gps_on_peg2d"] == (False, False)  # GPS on a Figure 1 task: in neither figure
    assert inside["untagged_out"] == (False, False)  # tag figure=none
    assert inside["swim_fig2"] == (False, True)  # the tag wins over the method
    # algo=cem with algo.policy=nn is the network method cem_nn
    assert by_id[ids["walk_cem"]].method == "cem_nn" and by_id[ids["cem"]].method == "cem"
    # the prior is part of a configuration only for methods that use it: the two REPS launches
    # (priors gmm and none) are one configuration
    assert by_id[ids["reps"]].config == by_id[ids["reps_other_prior"]].config
    assert by_id[ids["ours"]].config != by_id[ids["ours20"]].config


# -- Figure 1 -------------------------------------------------------------------------------------
def test_figure1_lines_labels_and_ilqg(paper):
    uri, ids, _ = paper
    data = _fig(uri, "1")
    assert sorted(data) == ["peg2d", "peg3d", "swimmer"]
    fig = report.paper_figure(report.FIGURES["1"], data)
    ax = fig.panel_axes["peg2d"]
    assert ax.get_title() == "2D insertion (peg2d)"
    assert _legend(ax) == ["ours (lqr), GMM, 5 samples (3 seeds)", "ours (lqr), no prior, 20 samples (2 seeds)",
                           "REPS, 100 samples (2 seeds)", "REPS (20 + 500), GMM (1 seed)", "RWR, 20 samples (1 seed)",
                           "CEM, 100 samples (1 seed)", "PILCO, 5 samples (1 seed)", "iLQG (true model), 2 seeds",
                           "peg length 0.5: no insertion above"]
    # ours: the mean over the 3 seeds against 5, 10, ... samples; the band spans the seeds' extremes
    ours = _line(ax, f"{ids['ours']}:target_distance")
    np.testing.assert_allclose(ours.get_xdata(), 5 * np.arange(1, STEPS + 1))
    np.testing.assert_allclose(ours.get_ydata(), np.mean(OURS, axis=0))
    assert ours.get_linestyle() == "-"
    # REPS: of its two launches (priors gmm/none: one configuration) the one with more seeds
    np.testing.assert_allclose(_line(ax, f"{ids['reps']}:target_distance").get_ydata(), np.mean(REPS, axis=0))
    # iLQG: black horizontal line at the mean over seeds of the final values
    il = _line(ax, "ilqg")
    assert np.allclose(il.get_ydata(), np.mean([v[-1] for v in ILQG])) and il.get_color() == "k"
    assert np.allclose(_line(ax, "peg_length").get_ydata(), 0.5)
    assert ax.get_yscale() == "log"  # ours spans 0.65 .. 0.0016: > 1.5 decades
    assert "line: mean over seeds; band: min-max over seeds" in fig.get_suptitle()
    assert "sweep:" not in fig.get_suptitle()  # these launches carry no sweep tag
    # a budget sweep's launches: the title names the sweep and says it is cut down
    data["peg2d"][0].launch.sweep = "figure1_budget"
    title = report.paper_figure(report.FIGURES["1"], data).get_suptitle()
    assert "(sweep: figure1_budget; fewer seeds and iterations than the paper)" in title
    data["peg2d"][0].launch.sweep = None
    # one color per configuration across panels; none for the gps run or the figure=none launch
    gids = {ln.get_gid() for a in fig.panel_axes.values() for ln in a.get_lines()}
    assert not any(g and (ids["gps_on_peg2d"] in g or ids["untagged_out"] in g) for g in gids)
    sw = fig.panel_axes["swimmer"]
    assert sw.get_yscale() == "linear" and "peg_length" not in {ln.get_gid() for ln in sw.get_lines()}
    assert [t.get_text() for t in fig.panel_axes["octopus"].texts] == ["no runs"]


def test_figure1_render_strips(paper, tmp_path):
    uri, ids, _ = paper
    client, data = report.figure_data(uri, "paper", "1", log=_quiet)
    ours = report.ours_for_strip(data["peg2d"])
    assert ours.launch.parent_run == ids["ours"]  # the GMM launch of algo=lqr
    desc, images = report.fetch_renders(client, ours, tmp_path)
    # 7 renders logged (iterations 1..7, red = 20 i): 5 evenly spaced, first and last included
    assert [it for it, _ in images] == [1, 3, 4, 5, 7]
    for it, img in images:
        assert np.allclose(img[..., 0], 20 * it / 255, atol=1e-6) and np.allclose(img[..., 2], 1.0)
    assert "seed 0" in desc and "train0" in desc
    strips = {"peg2d": (desc, images),
              "swimmer": report.fetch_renders(client, report.ours_for_strip(data["swimmer"]), tmp_path)}
    assert strips["swimmer"][1] == [] and "no renders logged by seed 0" in strips["swimmer"][0]
    fig = report.paper_figure(report.FIGURES["1"], data, strips=strips)
    imgs = [a for a in fig.axes if a.images]
    assert [a.get_title() for a in imgs] == ["iter 1", "iter 3", "iter 4", "iter 5", "iter 7"]
    np.testing.assert_allclose(imgs[2].images[0].get_array()[..., 0], 80 / 255, atol=1e-6)
    notes = [t.get_text() for a in fig.axes for t in a.texts]
    assert any("no renders logged by seed 0" in t for t in notes)


# -- Figure 2 -------------------------------------------------------------------------------------
def test_figure2_train_solid_test_dashed(paper):
    uri, ids, _ = paper
    log = []
    _, data = report.figure_data(uri, "paper", "2", log=log.append)
    # the lqr launch tagged figure=2 logs no policy metric: left out, with a note
    assert any("skipped ours (lqr), no prior, 20 samples" in m and ids["swim_fig2"] in m for m in log)
    fig = report.paper_figure(report.FIGURES["2"], data)
    ax = fig.panel_axes["peg2d_holes"]
    assert ax.get_title() == "2D insertion (peg2d_holes)"
    train = _line(ax, f"{ids['gps']}:policy_target_distance")
    test = _line(ax, f"{ids['gps']}:test_target_distance")
    assert (train.get_linestyle(), test.get_linestyle()) == ("-", "--") and train.get_color() == test.get_color()
    np.testing.assert_allclose(train.get_ydata(), np.mean(GPS_TRAIN, axis=0))
    np.testing.assert_allclose(test.get_ydata(), np.mean(GPS_TEST, axis=0))
    np.testing.assert_allclose(train.get_xdata(), 20 * np.arange(1, STEPS + 1))  # 4 conditions x 5 samples
    assert _legend(ax) == ["ours (GPS), GMM, 5 samples (2 seeds)", "ours (MDGPS), no prior, 20 samples (1 seed)",
                           "RWR, 20 samples (1 seed)", "peg length 0.5: no insertion above",
                           "training conditions", "test conditions"]
    assert "solid: training conditions, dashed: test conditions" in fig.get_suptitle()
    sw = fig.panel_axes["swimmer"]  # no test conditions: solid only
    assert [ln.get_linestyle() for ln in sw.get_lines()] == ["-"]
    walk = fig.panel_axes["walker"]
    assert _legend(walk)[:2] == ["ours (GPS), GMM, 5 samples (2 seeds)", "CEM, 40 samples (1 seed)"]
    np.testing.assert_allclose(_line(walk, f"{ids['walk_gps']}:policy_distance_travelled").get_ydata(),
                               [3.0, 3.5, 4.0, 4.2, 4.5, 4.8])
    assert [t.get_text() for t in fig.panel_axes["peg3d_holes"].texts] == ["no runs"]


# -- tables, files and the report run --------------------------------------------------------
def test_tables_files_and_report_run(paper, tmp_path, capsys):
    uri, ids, _ = paper
    out = tmp_path / "fig"
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("paper").experiment_id
    n_launches = len(report.open_launches(uri, "paper")[2])
    report.main(["tracking_uri=" + str(uri), "experiment=paper", "out=" + str(out)])
    printed = capsys.readouterr().out
    # progress: each figure announced before its files, with its seconds when it took over 1 s
    lines = printed.splitlines()
    for n in ("1", "2"):
        start = lines.index(f"Figure {n}: drawing ...")
        assert lines[start + 1:].index(f"wrote {out / f'figure{n}.png'}") >= 0
        timed = [ln for ln in lines if ln.startswith(f"Figure {n}: drawing: ")]
        assert len(timed) <= 1 and all(ln.endswith(" s") for ln in timed)
    assert "Figure 1: reading its runs ..." in lines and f"reading the curves of {n_launches} launch(es) ..." in lines
    for f in ("figure1.png", "figure1.pdf", "figure1_table.csv", "figure1_table.md", "figure2.png", "figure2.pdf",
              "figure2_table.csv", "figure2_table.md", "peg2d.png", "summary.csv"):
        assert (out / f).stat().st_size > 100, f
    rows = {(r["task"], r["label"]): r for r in _read_csv(out / "figure1_table.csv")}
    o = rows[("peg2d", "ours (lqr), GMM, 5 samples (3 seeds)")]
    finals = [v[-1] for v in OURS]
    assert float(o["final_mean"]) == pytest.approx(np.mean(finals), rel=1e-3)
    assert float(o["final_std"]) == pytest.approx(np.std(finals), rel=1e-3)
    # the mean curve first <= 0.01 and first < 0.5, in samples (5 per iteration)
    m = np.mean(OURS, axis=0)
    assert int(o["samples_to_threshold"]) == 5 * (1 + int(np.argmax(m <= 0.01)))
    assert int(o["samples_below_0.5"]) == 5 * (1 + int(np.argmax(m < 0.5)))
    assert o["seeds_reaching"] == f"{sum(np.any(np.array(v) <= 0.01) for v in OURS)}/3"
    assert float(o["time_iteration_s"]) == pytest.approx(np.mean([2.0, 3.0, 4.0]))  # per seed 2 + seed
    r = rows[("peg2d", "REPS, 100 samples (2 seeds)")]
    assert r["prior"] == "" and r["samples_to_threshold"] == "" and r["seeds_reaching"] == "0/2"
    assert int(r["samples_below_0.5"]) == 100 * (1 + int(np.argmax(np.mean(REPS, 0) < 0.5)))
    il = rows[("peg2d", "iLQG (true model), 2 seeds")]
    assert float(il["final_mean"]) == pytest.approx(0.07) and float(il["final_std"]) == pytest.approx(0.01)
    assert il["samples_to_threshold"] == "" and il["samples_per_iter"] == "0"
    md = (out / "figure1_table.md").read_text()
    assert "## 2D insertion (peg2d)" in md and "## octopus arm (octopus)" in md and "| 0.07 ± 0.01 |" in md
    rows2 = {(r["task"], r["method"]): r for r in _read_csv(out / "figure2_table.csv")}
    g = rows2[("peg2d_holes", "gps")]
    assert float(g["final_mean"]) == pytest.approx(np.mean([v[-1] for v in GPS_TRAIN]), rel=1e-3)
    assert float(g["test_final_mean"]) == pytest.approx(np.mean([v[-1] for v in GPS_TEST]), rel=1e-3)
    assert float(g["test_final_std"]) == pytest.approx(np.std([v[-1] for v in GPS_TEST]), rel=1e-3)
    assert g["metric"] == "policy_target_distance"
    assert rows2[("walker", "gps")]["fall_fraction"] == "0.0" and rows2[("walker", "cem_nn")]["fall_fraction"] == "0.0"
    # distance travelled >= 1 m (THRESHOLDS): the GPS walker at once, CEM's mean curve at step 3 (40 samples)
    assert rows2[("walker", "gps")]["samples_to_threshold"] == "5"
    assert rows2[("walker", "cem_nn")]["samples_to_threshold"] == "120"
    assert "## walking (walker)" in (out / "figure2_table.md").read_text()
    # the report run: tag, params, artifacts; not a launch
    reps = client.search_runs([exp], filter_string="tags.`gpsexp.role` = 'report'")
    assert len(reps) == 1 and f"logged report run {reps[0].info.run_id}" in printed
    run = reps[0]
    assert run.info.status == "FINISHED" and run.data.params["figure"] == "1,2,tasks"
    assert run.data.params["experiment"] == "paper" and run.data.params["tracking_uri"] == uri
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"figure1.png", "figure1.pdf", "figure1_table.csv", "figure1_table.md", "figure2.png",
            "figure2_table.md", "summary.csv", "peg2d.png"} <= arts
    assert len(report.open_launches(uri, "paper")[2]) == n_launches
    # --no-log: no second report run; --figure 1 writes only Figure 1's files
    out2 = tmp_path / "fig2"
    report.main(["tracking_uri=" + str(uri), "experiment=paper", "out=" + str(out2), "figure=1", "log=false"])
    assert sorted(p.name for p in out2.iterdir()) == ["figure1.pdf", "figure1.png", "figure1_table.csv",
                                                      "figure1_table.md"]
    assert len(client.search_runs([exp], filter_string="tags.`gpsexp.role` = 'report'")) == 1


def test_figure_without_runs_is_one_line_and_creates_nothing(paper, tmp_path, capsys, monkeypatch):
    uri, _, _ = paper
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        report.main(["tracking_uri=" + str(uri), "experiment=fig1only", "figure=2", "out=" + str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1
    assert err[0].startswith("gpsexp-report: error: no finished runs for Figure 2") and "figure=2" in err[0]
    assert list(tmp_path.iterdir()) == []
    c = MlflowClient(uri)
    assert not c.search_runs([c.get_experiment_by_name("fig1only").experiment_id],
                             filter_string="tags.`gpsexp.role` = 'report'")


def test_method_and_uri_helpers():
    assert report.method_of("rwr", {"algo.policy": "nn"}) == "rwr_nn"
    assert report.method_of("cem", {"algo.policy": "lingauss"}) == "cem"
    assert report.method_of("gps", {"algo.policy.hidden": "[40]"}) == "gps"  # gps's policy is its network config
    assert report.method_of("rwr_nn", {"algo.policy": "nn"}) == "rwr_nn"
    assert report._without_userinfo("http://user:secret@host:5000/mlflow") == "http://host:5000/mlflow"
    assert report._without_userinfo("sqlite:////tmp/x.db") == "sqlite:////tmp/x.db"
    assert report._figures_arg(None) == ["1", "2", "tasks"] and report._figures_arg(["2", "1"]) == ["1", "2"]


def test_a_tuned_variant_shares_its_defaults_colour_dash_dotted(tmp_path):
    """Figure 1 with a launch tagged variant=tuned beside the default of the same configuration:
    same colour, dash-dot line, its own legend entry; a variant without a drawn default gets a
    colour of its own; the strip shows the default launch; the palette has no repeated colour."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c = MlflowClient(uri)
    e = c.create_experiment("paper", artifact_location=(tmp_path / "art").as_uri())
    td = "target_distance"
    L = lambda *a, **k: _launch(c, e, tmp_path, *a, **k)  # noqa: E731
    rwr = L("peg2d", "rwr", "none", 20, [{td: _decay(0.9, 0.95)}])
    rwr_t = L("peg2d", "rwr", "none", 20, [{td: _decay(0.9, 0.9)}], tags={"variant": "tuned"})
    cem_t = L("peg2d", "cem", "none", 20, [{td: _decay(0.9, 0.92)}], tags={"variant": "tuned"})
    ours = L("peg2d", "lqr", "gmm", 5, [{td: _decay(0.6, 0.3)}], renders={1: 10})
    ours_t = L("peg2d", "lqr", "gmm", 5, [{td: _decay(0.6, 0.2)}], tags={"variant": "tuned"}, renders={1: 200})
    data = _fig(uri, "1")
    fig = report.paper_figure(report.FIGURES["1"], data)
    ax = fig.panel_axes["peg2d"]
    line = {k: _line(ax, f"{pid}:{td}") for k, pid in
            {"rwr": rwr, "rwr_t": rwr_t, "cem_t": cem_t, "ours": ours, "ours_t": ours_t}.items()}
    assert line["rwr_t"].get_color() == line["rwr"].get_color() and line["rwr_t"].get_linestyle() == "-."
    assert line["ours_t"].get_color() == line["ours"].get_color() and line["ours_t"].get_linestyle() == "-."
    assert line["rwr"].get_linestyle() == "-" and line["ours"].get_linestyle() == "-"
    assert line["cem_t"].get_linestyle() == "-"  # no default drawn: its own colour, solid
    assert line["cem_t"].get_color() not in {line["rwr"].get_color(), line["ours"].get_color()}
    assert "RWR, 20 samples [tuned] (1 seed)" in _legend(ax) and "RWR, 20 samples (1 seed)" in _legend(ax)
    assert report.ours_for_strip(data["peg2d"]).launch.parent_run == ours
    from matplotlib.colors import to_hex

    assert len({to_hex(p) for p in report.PALETTE}) == len(report.PALETTE)


def test_figure2_variants_keep_their_own_colour(tmp_path):
    """In Figure 2 (solid train, dashed test) a variant beside its default gets a colour of its own."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c = MlflowClient(uri)
    e = c.create_experiment("paper", artifact_location=(tmp_path / "art").as_uri())
    td = "target_distance"
    hist = [{td: _decay(0.5, 0.6), f"policy_{td}": _decay(0.5, 0.6), f"test_{td}": _decay(0.6, 0.8)}]
    a = _launch(c, e, tmp_path, "peg2d_holes", "mdgps", "gmm", 5, hist, conditions=4)
    b = _launch(c, e, tmp_path, "peg2d_holes", "mdgps", "gmm", 5, hist, conditions=4, tags={"variant": "tuned"})
    fig = report.paper_figure(report.FIGURES["2"], _fig(uri, "2"))
    ax = fig.panel_axes["peg2d_holes"]
    la, lb = _line(ax, f"{a}:policy_{td}"), _line(ax, f"{b}:policy_{td}")
    assert la.get_color() != lb.get_color() and la.get_linestyle() == lb.get_linestyle() == "-"


def test_palette_cycles_past_its_end(monkeypatch):
    """More configurations than PALETTE colours: the colours cycle in order (the 15th gets the
    first colour again, the 16th the second), and a variant still shares its base's colour."""
    n = len(report.PALETTE)
    keys = [f"m{i:02d}" for i in range(n + 2)]
    from gpsexp.report import figures

    monkeypatch.setattr(figures, "_key", lambda c: c)
    monkeypatch.setattr(figures, "_base_key", lambda c: c.split(" [")[0])
    monkeypatch.setattr(figures, "_order", lambda c: c)
    colors, shared = report._colors(keys + ["m00 [tuned]"])
    assert [colors[k] for k in keys] == report.PALETTE + report.PALETTE[:2]
    assert colors["m00 [tuned]"] == report.PALETTE[0] and shared == {"m00 [tuned]"}


def test_task_option_keeps_only_those_panels(paper, tmp_path, capsys):
    uri, ids, _ = paper
    one = report.FIGURES["1"].only(["swimmer"])
    assert one.tasks == ("swimmer",) and report.FIGURES["1"].only(None) is report.FIGURES["1"]
    assert report.FIGURES["2"].only(["walker", "peg2d_holes"]).tasks == ("peg2d_holes", "walker")  # paper order
    data = _fig(uri, "1", tasks=["swimmer"])
    fig = report.paper_figure(one, data)
    assert list(fig.panel_axes) == ["swimmer"] and len(fig.subfigs) == 1
    assert tuple(fig.get_size_inches()) == (8.0, 5.25)  # one panel: one column, the title wrapped to fit
    lines = fig.get_suptitle().splitlines()
    assert max(map(len, lines)) <= 88 and "line: mean over seeds" in fig.get_suptitle()
    out = tmp_path / "sw"
    report.main(["tracking_uri=" + str(uri), "experiment=paper", "out=" + str(out), "figure=1",
                 "task=swimmer", "log=false"])
    assert {r["task"] for r in _read_csv(out / "figure1_table.csv")} == {"swimmer"}
    md = (out / "figure1_table.md").read_text()
    assert "## swimming (swimmer)" in md and "peg2d" not in md
    capsys.readouterr()
    # a task that is not one of the figure's panels: one line, nothing written
    with pytest.raises(SystemExit) as e:
        report.main(["tracking_uri=" + str(uri), "experiment=paper", "out=" + str(tmp_path / "w"), "figure=1",
                     "task=walker", "log=false"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1
    assert err[0] == ("gpsexp-report: error: Figure 1 has no panel for task walker (its tasks: peg2d, peg3d, "
                      "octopus, swimmer)")
    assert not (tmp_path / "w").exists()


def test_long_legend_labels_get_one_column_and_stay_inside_the_figure(tmp_path):
    """Figure 2 with tuned and default_heldout launches (labels of 50-70 characters): each
    panel's legend is one column (two would be wider than the panel) and, drawn, lies inside the
    figure; the drawn panel keeps the width of the empty ones but for its y label. Short labels: two columns."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c = MlflowClient(uri)
    e = c.create_experiment("paper", artifact_location=(tmp_path / "art").as_uri())
    td = "target_distance"
    hist = [{td: _decay(0.5, 0.6), f"policy_{td}": _decay(0.5, 0.6), f"test_{td}": _decay(0.6, 0.8)}]
    for variant, kl in (("default_heldout", "1.0"), ("tuned", "1.2296071107325712")):
        _launch(c, e, tmp_path, "peg2d_holes", "mdgps", "gmm", 5, hist, conditions=4,
                params={"algo.kl_step": kl}, tags={"variant": variant, "tuned": "algo.kl_step"})
    for variant, beta in (("default_heldout", "1.0"), ("tuned", "6.074996073425697")):
        _launch(c, e, tmp_path, "peg2d_holes", "rwr_nn", "none", 20, hist, conditions=4,
                params={"algo.beta": beta, "algo.policy": "nn"}, tags={"variant": variant, "tuned": "algo.beta"})
    for variant, frac in (("default_heldout", "0.2"), ("tuned", "0.2694619197355619")):
        _launch(c, e, tmp_path, "peg2d_holes", "cem_nn", "none", 20, hist, conditions=4,
                params={"algo.elite_fraction": frac, "algo.policy": "nn"},
                tags={"variant": variant, "tuned": "algo.elite_fraction"})
    fig = report.paper_figure(report.FIGURES["2"], _fig(uri, "2"))
    ax = fig.panel_axes["peg2d_holes"]
    labels = _legend(ax)
    assert "ours (MDGPS), GMM, 5 samples [default_heldout, kl_step 1] (1 seed)" in labels
    assert "ours (MDGPS), GMM, 5 samples [tuned, kl_step 1.23] (1 seed)" in labels
    assert "RWR, 20 samples [default_heldout, beta 1] (1 seed)" in labels
    assert "CEM, 20 samples [default_heldout, elite_fraction 0.2] (1 seed)" in labels
    sub = ax.get_figure(root=False)
    legend = next(a.get_legend() for a in sub.axes if a.get_legend() is not None)
    assert legend._ncols == 1
    fig.canvas = None  # a fresh Agg canvas
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    box, whole = legend.get_window_extent(renderer), fig.bbox
    assert whole.x0 <= box.x0 and box.x1 <= whole.x1 and whole.y0 <= box.y0 and box.y1 <= whole.y1, (box, whole)
    widths = [a.get_window_extent(renderer).width for a in fig.panel_axes.values()]
    assert min(widths) > 0.8 * max(widths), widths  # the y label's and ticks' room only
    from matplotlib.lines import Line2D

    short = [Line2D([], [], label="RWR, 20 samples (2 seeds)") for _ in range(4)]
    assert report.legend_columns(short, 6.5) == 2
    assert report.legend_columns([Line2D([], [], label="x" * 75)], 6.5) == 1


def test_the_walkers_upright_distance_is_maximized(tmp_path):
    """A launch whose metric type is upright_displacement (the walker's) has goal max, like the
    swimmer's displacement: its Figure 2 row counts the samples to 1 m travelled (>= 1.0); it
    was read as a distance to minimize, with no threshold."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c = MlflowClient(uri)
    e = c.create_experiment("paper", artifact_location=(tmp_path / "art").as_uri())
    m = "distance_travelled"
    up = [0.0, 0.4, 1.2, 1.5]
    hist = [{m: up, f"policy_{m}": up}, {m: up, f"policy_{m}": [0.0, 0.2, 0.6, 1.1]}]
    _launch(c, e, tmp_path, "walker", "mdgps", "gmm", 5, hist, metric=m,
            params={"task.metric.type": "upright_displacement"})
    _, _, launches = report.open_launches(uri, "paper")
    assert [la.goal for la in launches] == ["max"]
    rows = report.figure_rows(report.FIGURES["2"], _fig(uri, "2"))
    (row,) = [r for r in rows if r["task"] == "walker"]
    assert row["goal"] == "max" and float(row["threshold"]) == 1.0
    from gpsexp.config import MAXIMIZED_METRIC_TYPES

    assert set(MAXIMIZED_METRIC_TYPES) == {"displacement", "upright_displacement"}


def test_a_configuration_without_a_finished_seed_is_named_under_its_panel(tmp_path):
    """Figure 2's table lists, under the walker's panel, the configuration whose seeds all failed
    (ours without a prior at 20 samples: its fitted dynamics diverge), with the seeds' statuses
    and the first error, since neither the figure nor the table can show it; a panel whose only
    launch failed says "no runs" and names it too."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c = MlflowClient(uri)
    e = c.create_experiment("gpsexp", artifact_location=(tmp_path / "art").as_uri())
    _launch(c, e, tmp_path, "walker", "gps", "gmm", 5, [{"distance_travelled": [3.0, 3.1, 3.2],
                                                          "policy_distance_travelled": [0.0, 0.5, 1.2]}],
            metric="distance_travelled")

    def failed(task, algo, error, statuses):
        t = {"task": task, "algo": algo, "prior": "none", "samples": "20"}
        ps = {"seeds": str(len(statuses)), "task.metric.name": "distance_travelled", "algo.name": algo,
              "prior.name": "none", "task.metric.type": "upright_displacement"}
        parent = c.create_run(e, start_time=5000, tags={**t, "gpsexp.role": "parent"})
        c.log_batch(parent.info.run_id, params=[Param(k, v) for k, v in ps.items()])
        for seed, status in enumerate(statuses):
            r = c.create_run(e, start_time=5001 + seed, tags={**t, "seed": str(seed), "gpsexp.role": "seed",
                                                               "mlflow.parentRunId": parent.info.run_id})
            c.log_batch(r.info.run_id, params=[Param(k, v) for k, v in {**ps, "seed": str(seed)}.items()])
            if status == "FAILED":
                c.set_tag(r.info.run_id, "gpsexp.error", f"run {r.info.run_id} failed at iteration 1: {error}")
            c.set_terminated(r.info.run_id, status)
        c.set_terminated(parent.info.run_id, "FAILED")

    failed("walker", "gps", "NotPositiveDefinite: Quu not positive definite at time step 499", ["FAILED", "FAILED"])
    failed("swimmer", "mdgps", "ValueError: boom", ["FAILED", "KILLED"])
    launches = report.open_launches(uri, "gpsexp")[2]
    gone = report.not_drawn(launches, report.FIGURES["2"])
    assert set(gone) == {"walker", "swimmer"}
    (w,) = gone["walker"]
    assert w.startswith("gps: no prior, 20 samples: 1 launch(es), seed runs 2 FAILED; first error: run ")
    assert w.endswith("failed at iteration 1: NotPositiveDefinite: Quu not positive definite at time step 499")
    assert "seed runs 1 FAILED, 1 KILLED; first error:" in gone["swimmer"][0]
    out = tmp_path / "rep"
    report.main(["tracking_uri=" + str(uri), "out=" + str(out), "figure=2", "log=false"])
    md = (out / "figure2_table.md").read_text()
    walker = md.split("## walking (walker)")[1]
    assert "| ours (GPS), GMM, 5 samples (1 seed) |" in walker
    assert "Not drawn (no finished seed run):\n\n- gps: no prior, 20 samples: 1 launch(es), seed runs 2 FAILED" in walker
    swim = md.split("## swimming (swimmer)")[1].split("## walking")[0]
    assert swim.startswith("\n\nno runs\n\nNot drawn (no finished seed run):\n\n- mdgps: no prior, 20 samples")
    assert "Not drawn" not in md.split("## swimming")[0]  # the insertion panels: nothing failed there


def test_figure2_shows_the_final_policy_animation(paper, tmp_path, capsys):
    """Beside Figure 2's panels: ours' last logged policy animation (video_every) is copied to
    figure2_<task>_policy.gif and shown in figure2_table.md; a panel whose run logged none says so."""
    uri, ids, _ = paper
    out = tmp_path / "anim"
    report.main(["tracking_uri=" + str(uri), "experiment=paper", "out=" + str(out), "figure=2", "log=false"])
    printed = capsys.readouterr().out
    assert (out / "figure2_swimmer_policy.gif").read_bytes() == b"GIF89a-iteration-6"  # the last one
    md = (out / "figure2_table.md").read_text()
    assert "![swimmer](figure2_swimmer_policy.gif)" in md and "iteration 6" in md
    assert not (out / "figure2_walker_policy.gif").exists()
    assert "Figure 2, walker: no animation logged by seed 0" in printed
