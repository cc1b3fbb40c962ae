"""gpsexp-report: which runs a curve uses, legends, y scale, summary.csv, read-only store checks.

Two stores: one written by the real runner (reach2d, small), and hand-made launches with known
metric values (so the expected means, thresholds and choices are computed here independently)."""
from __future__ import annotations

import csv
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient

from gpsexp import report

SMALL = ["task=reach2d", "iterations=3", "samples=2", "render_every=0", "checkpoint_every=0", "n_jobs=1"]


@pytest.fixture(autouse=True)
def _no_env_store(monkeypatch):
    """The runner's mlflow.set_tracking_uri exports MLFLOW_TRACKING_URI in this process."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


# -- stores -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def runner_store(tmp_path_factory):
    """Real runs: launch A (GMM, 2 seeds, all finished), a later launch B of the same config
    with one seed set FAILED, a no-prior launch and a no-prior launch with window 2."""
    from gpsexp import runner
    from gpsexp.config import compose

    root = tmp_path_factory.mktemp("runner_store")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    # an earlier in-process run (mlflow.set_tracking_uri) may have exported MLFLOW_TRACKING_URI:
    # name the store explicitly
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    ids = {}
    for name, extra in (("A", ["seeds=2"]), ("B", ["seeds=2"]), ("none", ["prior=none", "seeds=1"]),
                        ("none_w2", ["prior=none", "prior.window=2", "seeds=1"])):
        res = runner.run(compose([*SMALL, *extra, f"output_root={root}", f"tracking_uri={uri}"]))
        assert all(r.status == "FINISHED" for r in res)
        client = MlflowClient(uri)
        ids[name] = client.get_run(res[0].run_id).data.tags["mlflow.parentRunId"]
        ids[name + "_seeds"] = [r.run_id for r in res]
    client.set_terminated(ids["B_seeds"][1], "FAILED")
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    return root, uri, ids


def _launch(client, exp_id, task, prior, samples, seeds, start, *, window=None, n_seeds=None,
            metric="target_distance"):
    """A hand-made launch shaped like the runner's: seeds = {seed: (status, {key: {step: value}})}."""
    tags = {"task": task, "algo": "lqr", "prior": prior, "samples": str(samples)}
    params = {"seeds": str(n_seeds or len(seeds)), "task.metric.name": metric,
              "task.metric.type": "displacement" if metric == "distance_travelled" else "min_distance"}
    if window is not None:
        params["prior.window"] = str(window)
    parent = client.create_run(exp_id, start_time=start, tags={**tags, "gpsexp.role": "parent"})
    pid = parent.info.run_id
    ps = [Param(k, v) for k, v in params.items()]
    client.log_batch(pid, params=ps)
    for seed, (status, hist) in seeds.items():
        r = client.create_run(exp_id, start_time=start + 1 + seed, tags={
            **tags, "seed": str(seed), "gpsexp.role": "seed", "mlflow.parentRunId": pid})
        ms = [Metric(k, float(v), 0, int(s)) for k, h in hist.items() for s, v in h.items()]
        client.log_batch(r.info.run_id, metrics=ms, params=ps)
        client.set_terminated(r.info.run_id, status)
    client.set_terminated(pid, "FINISHED")
    return pid


def _hist(samples_per_iter, values, steps=None, time_key="time/iteration_s", time=0.5):
    steps = list(range(1, len(values) + 1)) if steps is None else steps
    return {"samples": {s: samples_per_iter * s for s in steps}, "metric": dict(zip(steps, values)),
            time_key: {s: time for s in steps}}


def _named(h, metric="target_distance"):
    return {(metric if k == "metric" else k): v for k, v in h.items()}


@pytest.fixture(scope="module")
def crafted(tmp_path_factory):
    """Hand-made launches with known values in experiment 'crafted'.

    peg2d GMM/5: P1 (start 1000): seed 0 steps 1-4, seed 1 misses step 3, seed 2 RUNNING with 2
    steps; P2 (2000): 3 finished seeds of 2 steps; P3 (500): like P2, earlier. The rule draws P2.
    peg2d no prior/20 and no prior window 2/20; swimmer GMM/5 logging the old `time_iteration_s`."""
    root = tmp_path_factory.mktemp("crafted")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("crafted", artifact_location=(root / "art").as_uri())
    v = {}
    s0 = [0.9, 0.1, 0.01, 0.0001]
    s1 = [0.8, 0.2, 0.0003]  # steps 1, 2, 4
    v["P1"] = _launch(client, exp, "peg2d", "gmm", 5, {
        0: ("FINISHED", _named(_hist(5, s0))),
        1: ("FINISHED", _named(_hist(5, s1, steps=[1, 2, 4]))),
        2: ("RUNNING", _named(_hist(5, [0.7, 0.3])))}, 1000)
    two = {i: ("FINISHED", _named(_hist(5, [0.9, 0.5 + 0.1 * i]))) for i in range(3)}
    v["P2"] = _launch(client, exp, "peg2d", "gmm", 5, two, 2000)
    v["P3"] = _launch(client, exp, "peg2d", "gmm", 5, two, 500)
    v["none"] = _launch(client, exp, "peg2d", "none", 20, {
        i: ("FINISHED", _named(_hist(20, [0.9, 0.5, 0.2]))) for i in range(2)}, 3000, window=0)
    v["none_w2"] = _launch(client, exp, "peg2d", "none", 20, {
        0: ("FINISHED", _named(_hist(20, [0.9, 0.4, 0.05])))}, 3000, window=2, n_seeds=3)
    v["swim"] = _launch(client, exp, "swimmer", "gmm", 5, {
        0: ("FINISHED", _named(_hist(5, [0.01, 0.5, 1.5, 3.0], time_key="time_iteration_s", time=2.0),
                               "distance_travelled")),
        1: ("FINISHED", _named(_hist(5, [0.02, 0.9, 1.1, 2.0], time_key="time_iteration_s", time=4.0),
                               "distance_travelled"))}, 4000, metric="distance_travelled")
    client.create_experiment("empty", artifact_location=(root / "art2").as_uri())
    v["s0"], v["s1"] = s0, s1
    return uri, v


def _read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _labels(fig):
    return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]


# -- runner store -----------------------------------------------------------------------------
def test_report_of_real_runs(runner_store, tmp_path, capsys):
    root, uri, ids = runner_store
    out = tmp_path / "fig"
    report.main(["output_root=" + str(root), "out=" + str(out)])
    printed = capsys.readouterr().out
    assert (out / "reach2d.png").stat().st_size > 1000
    rows = _read_csv(out / "summary.csv")
    # the old header/row prefix (moved from test_pipeline) still holds
    header = (out / "summary.csv").read_text().splitlines()[0]
    assert header.startswith("task,algo,prior,samples_per_iter,seeds,iterations,total_samples,metric")
    gmm = [r for r in rows if r["prior"] == "gmm"]
    assert len(gmm) == 1  # two launches of one configuration: one curve
    g = gmm[0]
    # A (2/2 finished) beats the later B (1/2 finished: most finished seeds first)
    assert g["parent_run"] == ids["A"] and g["launches"] == "2"
    assert (g["seeds"], g["seeds_total"], g["iterations"], g["total_samples"]) == ("2", "2", "3", "6")
    assert f"parent run {ids['A']}" in printed
    # final mean/std: independently from the seed runs' histories
    c = MlflowClient(uri)
    finals = [max(c.get_metric_history(r, "target_distance"), key=lambda m: m.step).value for r in ids["A_seeds"]]
    assert float(g["final_mean"]) == pytest.approx(np.mean(finals), rel=1e-3)
    assert float(g["final_std"]) == pytest.approx(np.std(finals), rel=1e-3, abs=1e-6)
    times = [m.value for r in ids["A_seeds"] for k in ("time/iteration_s", "time_iteration_s")
             for m in c.get_metric_history(r, k)]
    assert len(times) == 6 and float(g["time_iteration_s"]) == pytest.approx(np.mean(times), rel=1e-3)
    assert g["threshold"] == "0.01" and g["seeds_reaching"].endswith("/2")
    none = {r["prior_window"]: r for r in rows if r["prior"] == "none"}
    assert none["0"]["parent_run"] == ids["none"] and none["2"]["parent_run"] == ids["none_w2"]
    # reach2d is a panel of neither paper figure: both skipped with a note, not an error
    assert "no finished runs for Figure 1" in printed and "no finished runs for Figure 2" in printed
    assert not (out / "figure1.png").exists()
    # the report run: tag gpsexp.role=report, the files as artifacts, and never a launch
    exp = c.get_experiment_by_name("gpsexp").experiment_id
    runs = c.search_runs([exp], filter_string="tags.`gpsexp.role` = 'report'")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    assert {a.path for a in c.list_artifacts(runs[0].info.run_id)} == {"reach2d.png", "summary.csv"}
    assert runs[0].data.params["out"] == str(out.resolve()) and runs[0].data.params["figure"] == "1,2,tasks"

    # legends from the figure object
    data = report.collect(uri, "gpsexp", log=lambda *_: None)
    labels = _labels(report.figure("reach2d", data["reach2d"]))
    assert labels == ["GMM, 2 samples (2 seeds)", "no prior, 2 samples (1 seed)",
                      "no prior, window 2, 2 samples (1 seed)"]


def test_run_option_draws_the_chosen_launch(runner_store, tmp_path):
    root, uri, ids = runner_store
    out = tmp_path / "fig"
    report.main(["output_root=" + str(root), "out=" + str(out), "run=" + str(ids["B"])])
    g = [r for r in _read_csv(out / "summary.csv") if r["prior"] == "gmm"][0]
    assert g["parent_run"] == ids["B"] and (g["seeds"], g["seeds_total"]) == ("1", "2")
    data = report.collect(uri, "gpsexp", runs=[ids["B"]], log=lambda *_: None)
    assert "GMM, 2 samples (1/2 seeds)" in _labels(report.figure("reach2d", data["reach2d"]))


# -- crafted store ------------------------------------------------------------------------------
def test_launch_rule_and_step_alignment(crafted):
    uri, v = crafted
    log = []
    data = report.collect(uri, "crafted", log=log.append)
    peg = {(c.launch.prior, c.launch.window): c for c in data["peg2d"]}
    assert peg[("gmm", None)].launch.parent_run == v["P2"]  # 3 seeds beat 2 seeds x 4 steps; later beats P3
    assert any(v["P2"] in line and "of 3 launches" in line for line in log)
    p1 = report.collect(uri, "crafted", tasks=["peg2d"], runs=[v["P1"]], log=lambda *_: None)["peg2d"]
    c = next(c for c in p1 if c.launch.prior == "gmm")
    assert c.launch.parent_run == v["P1"] and c.seeds_used == 2  # the RUNNING seed is left out
    # aligned by step: seed 1 has no step 3, so the curve has steps 1, 2, 4 (not truncated to the
    # RUNNING seed's 2 steps, and step 4 pairs seed 0's 4th value with seed 1's 3rd)
    assert list(c.steps) == [1, 2, 4]
    s0, s1 = v["s0"], v["s1"]
    np.testing.assert_allclose(np.nanmean(c.values["target_distance"], 0),
                               [(s0[0] + s1[0]) / 2, (s0[1] + s1[1]) / 2, (s0[3] + s1[2]) / 2])
    np.testing.assert_allclose(c.samples, [5, 10, 20])
    fig = report.figure("peg2d", p1)
    assert "GMM, 5 samples (2/3 seeds)" in _labels(fig)
    assert fig.axes[0].get_yscale() == "log"  # 0.85 .. 0.00015: > 1.5 decades


def test_legends_band_note_and_scales(crafted):
    uri, v = crafted
    data = report.collect(uri, "crafted", log=lambda *_: None)
    fig = report.figure("peg2d", data["peg2d"])
    assert _labels(fig) == ["GMM, 5 samples (3 seeds)", "no prior, 20 samples (2 seeds)",
                            "no prior, window 2, 20 samples (1/3 seeds)"]
    ax = fig.axes[0]
    assert ax.get_legend().get_title().get_text() == "line: mean over seeds; band: min-max over seeds"
    assert ax.get_yscale() == "linear"  # the drawn curves: 0.9 .. 0.05, 1.3 decades
    assert report.figure("peg2d", data["peg2d"], yscale="log").axes[0].get_yscale() == "log"
    swim = report.figure("swimmer", data["swimmer"])  # 0.015 .. 2.5 m: travelled distances stay linear
    assert swim.axes[0].get_yscale() == "linear"
    # the band is the min-max over seeds: its polygon spans exactly the seeds' extremes
    band = swim.axes[0].collections[0].get_paths()[0].vertices
    assert band[:, 1].min() == pytest.approx(0.01) and band[:, 1].max() == pytest.approx(3.0)


def test_curve_label_texts():
    assert report.curve_label(None, "gmm", None, 5, 2, 3) == "GMM, 5 samples (2/3 seeds)"
    assert report.curve_label(None, "none", 0, 20, 3, 3) == "no prior, 20 samples (3 seeds)"
    assert report.curve_label(None, "none", 2, 20, 1, 1) == "no prior, window 2, 20 samples (1 seed)"
    assert report.curve_label(None, "window", 3, 5, 0, 3) == "window prior, window 3, 5 samples (0/3 seeds)"
    assert report.curve_label("gps", "gmm", None, 5, 3, 3) == "gps: GMM, 5 samples (3 seeds)"  # several algos


def test_log_scale_rule():
    assert report.use_log_scale([np.array([0.9, 0.1, 1e-4])], "min")
    assert not report.use_log_scale([np.array([0.9, 0.1, 0.03])], "min")  # 1.48 decades
    assert report.use_log_scale([np.array([0.9, 0.1]), np.array([0.02])], "min")  # across curves: 1.65
    assert not report.use_log_scale([np.array([0.001, 3.0])], "max")  # distance travelled
    assert not report.use_log_scale([np.array([-0.1, 1e-4, 0.9])], "min")  # not all positive
    assert report.use_log_scale([np.array([0.5, 0.4])], "min", "log")
    assert not report.use_log_scale([np.array([0.9, 1e-4])], "min", "linear")
    with pytest.raises(ValueError, match="yscale 'lg'"):
        report.use_log_scale([np.array([1.0])], "min", "lg")


def test_summary_of_crafted_runs(crafted, tmp_path):
    uri, v = crafted
    out = tmp_path / "fig"
    report.main(["tracking_uri=" + str(uri), "experiment=crafted", "out=" + str(out), "run=" + str(v["P1"]),
                 "threshold=swimmer:distance_travelled=1.2"])
    assert (out / "peg2d.png").is_file() and (out / "swimmer.png").is_file()
    rows = {(r["task"], r["prior"], r["prior_window"]): r for r in _read_csv(out / "summary.csv")}
    p1 = rows[("peg2d", "gmm", "")]
    s0, s1 = v["s0"], v["s1"]
    assert p1["parent_run"] == v["P1"] and (p1["seeds"], p1["seeds_total"], p1["launches"]) == ("2", "3", "3")
    assert float(p1["final_mean"]) == pytest.approx((s0[3] + s1[2]) / 2, rel=1e-3)
    assert float(p1["final_std"]) == pytest.approx(abs(s0[3] - s1[2]) / 2, rel=1e-3)
    # threshold 0.01: the mean curve (0.85, 0.15, 0.00015) first reaches it at step 4 = 20 samples;
    # both seeds at step 4 on the aligned steps 1, 2, 4 (seed 0's step 3 is not among them)
    assert (p1["threshold"], p1["samples_to_threshold"], p1["seeds_reaching"],
            p1["samples_to_threshold_range"]) == ("0.01", "20", "2/2", "20")
    assert float(p1["time_iteration_s"]) == 0.5
    w2 = rows[("peg2d", "none", "2")]
    assert (w2["seeds"], w2["seeds_total"], w2["samples_to_threshold"], w2["seeds_reaching"]) == ("1", "3", "", "0/1")
    swim = rows[("swimmer", "gmm", "")]
    # distance travelled >= 1.2 (overridden for the swimmer): mean (0.015, 0.7, 1.3, 2.5) at step 3;
    # seed 0 at step 3 (15), seed 1 at step 4 (20); the old `time_iteration_s` is read
    assert (swim["goal"], swim["threshold"], swim["samples_to_threshold"], swim["samples_to_threshold_range"]) \
        == ("max", "1.2", "15", "15-20")
    assert float(swim["time_iteration_s"]) == 3.0 and float(swim["best_mean"]) == 2.5


def test_threshold_lookup_and_bad_option(capsys):
    assert report.threshold_for("peg2d", "target_distance", "min") == 0.01
    assert report.threshold_for("octopus", "target_distance", "min", {"octopus:target_distance": 0.05}) == 0.05
    assert report.threshold_for("peg2d", "target_distance", "min", {"octopus:target_distance": 0.05}) == 0.01
    assert report.threshold_for("peg2d", "target_distance", "min", {"target_distance": 0.02}) == 0.02
    assert report.threshold_for("x", "unknown_metric", "min") is None
    with pytest.raises(SystemExit) as e:
        report.main(["threshold=target_distance"])
    assert e.value.code == 2 and "threshold=['target_distance'] is not allowed: use a list of [task:]metric=value" \
        in capsys.readouterr().err


# -- wrong stores: one line, exit code 2, no file ---------------------------------------------
def _fails(argv, capsys, *needles):
    with pytest.raises(SystemExit) as e:
        report.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2
    assert len(err) == 1 and err[0].startswith("gpsexp-report: error: "), err
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


def _tree(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def test_missing_sqlite_file_creates_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "old.db").write_bytes(b"")
    out = tmp_path / "fig"
    before = _tree(tmp_path)
    uri = f"sqlite:///{tmp_path / 'nope.db'}"
    _fails(["tracking_uri=" + str(uri), "out=" + str(out)], capsys, uri, "does not exist", "old.db")
    _fails(["output_root=" + str(tmp_path / "no" / "such"), "out=" + str(out)], capsys,
           "mlflow.db does not exist", "does not exist either")
    # an existing file that is not an MLflow database is not migrated into one
    _fails(["tracking_uri=" + str(f"sqlite:///{tmp_path / 'old.db'}"), "out=" + str(out)], capsys, "without MLflow's tables")
    assert (tmp_path / "old.db").stat().st_size == 0
    assert _tree(tmp_path) == before


def test_directory_without_store_creates_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "outputs" / "mlruns").mkdir(parents=True)
    before = _tree(tmp_path)
    # the default store of --output-root (sqlite file) is not there, but an mlruns/ directory is
    _fails(["output_root=outputs"], capsys, "outputs/mlflow.db does not exist", "mlruns/")
    # a file store path: a directory without experiments
    _fails(["tracking_uri=" + str(tmp_path / "outputs")], capsys, "holds no experiment", "mlruns/")
    _fails(["tracking_uri=" + str((tmp_path / "elsewhere").as_uri())], capsys, "does not exist")
    assert _tree(tmp_path) == before


def test_unreachable_server(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    uri = f"http://127.0.0.1:{port}"
    _fails(["tracking_uri=" + str(uri), "out=" + str(tmp_path / "fig")], capsys, uri, "unreachable")
    assert _tree(tmp_path) == []


def test_unknown_experiment_task_and_run(crafted, tmp_path, capsys, monkeypatch):
    uri, v = crafted
    monkeypatch.chdir(tmp_path)
    out = str(tmp_path / "fig")
    _fails(["tracking_uri=" + str(uri), "experiment=nope", "out=" + str(out)], capsys,
           "no experiment 'nope'", uri, "crafted")
    _fails(["tracking_uri=" + str(uri), "experiment=empty", "out=" + str(out)], capsys, "no seed runs in experiment 'empty'")
    _fails(["tracking_uri=" + str(uri), "experiment=crafted", "task=peg9d", "out=" + str(out)], capsys,
           "peg9d", "tasks there: peg2d, swimmer")
    _fails(["tracking_uri=" + str(uri), "experiment=crafted", "task=swimmer", "run=" + str(v["P2"]), "out=" + str(out)],
           capsys, "among tasks swimmer")
    _fails(["tracking_uri=" + str(uri), "experiment=crafted", "run=" + str("0" * 32), "out=" + str(out)], capsys,
           "--run " + "0" * 32)
    seed = MlflowClient(uri).search_runs(
        [MlflowClient(uri).get_experiment_by_name("crafted").experiment_id],
        filter_string=f"tags.`mlflow.parentRunId` = '{v['P2']}'")[0].info.run_id
    _fails(["tracking_uri=" + str(uri), "experiment=crafted", "run=" + str(seed), "out=" + str(out)], capsys,
           "is a seed run", v["P2"])
    _fails(["tracking_uri=" + str(uri), "experiment=crafted", "run=" + str(v["P2"]), "run=" + str(v["P3"]), "out=" + str(out)],
           capsys, "one configuration")
    assert _tree(tmp_path) == []


def test_console_script_error_is_one_line(tmp_path):
    """Also: an explicit --output-root wins over $MLFLOW_TRACKING_URI."""
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "gpsexp.report", "output_root=" + str(tmp_path / "x")],
                       capture_output=True, text=True, cwd=tmp_path,
                       env={**env, "PYTHONPATH": root, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'env.db'}"}, timeout=300)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        f"gpsexp-report: error: no MLflow store at sqlite:///{tmp_path / 'x' / 'mlflow.db'}: "
        f"{tmp_path / 'x' / 'mlflow.db'} does not exist; {tmp_path / 'x'} does not exist either"]
    assert _tree(tmp_path) == []


def test_a_relogged_step_keeps_its_latest_value(tmp_path):
    """report._history: a step logged twice (a resumed run re-logs the steps its checkpoint covers)
    reads as the value logged last, whatever order the store returns them in."""
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    from gpsexp.report.launches import _history

    c = MlflowClient(f"sqlite:///{tmp_path / 'm.db'}")
    e = c.create_experiment("x", artifact_location=(tmp_path / "a").as_uri())
    rid = c.create_run(e).info.run_id
    c.log_batch(rid, metrics=[Metric("m", 1.0, 2000, 2), Metric("m", 9.0, 1000, 1), Metric("m", 5.0, 3000, 2),
                              Metric("m", 7.0, 1500, 3)])
    assert _history(c, rid, "m") == {1: 9.0, 2: 5.0, 3: 7.0}


def test_the_earlier_flags_still_work_with_a_deprecation_line(runner_store, tmp_path, capsys):
    """gpsexp-report takes key=value as gpsexp does; the earlier --figure style works one more
    release and says so on stderr; a bad value there is the same one line."""
    root, uri, ids = runner_store
    out = tmp_path / "fig"
    report.main(["--output-root", str(root), "--out", str(out), "--figure", "tasks", "--no-log"])
    err = capsys.readouterr().err
    assert "--figure, --no-log, --out, --output-root are deprecated" in err and "use key=value" in err
    assert (out / "summary.csv").is_file()
    for bad in (["--figure", "7"], ["figure=abc"]):
        with pytest.raises(SystemExit) as e:
            report.main(bad)
        lines = capsys.readouterr().err.splitlines()  # the one error line, no deprecation note before it
        assert e.value.code == 2 and len(lines) == 1 and "is not allowed: use a non-empty list of one of 1, 2" in lines[0]


def test_help_lists_every_key_with_its_default(capsys):
    from gpsexp.schema.commands import ReportConfig
    from gpsexp.schema.fields import keys_of

    report.main(["--help"])
    out = capsys.readouterr().out
    assert out.startswith("gpsexp-report: ") and "examples:" in out and "figure=1" in out
    for key in keys_of(ReportConfig):
        assert f"\n  {key} " in out, key
