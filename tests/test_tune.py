"""Tuning a method's main parameter with Hydra's Optuna sweeper (sweeps/tune_*.yaml, issue 11's
fair baselines): the objective the ``gpsexp`` app returns, the tune configs' search spaces, and a
real two-trial Optuna sweep on reach2d whose best value is the better trial's final metric."""
from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from gpsexp.config import compose
from gpsexp.runner import SeedResult, objective

ROOT = Path(__file__).resolve().parent.parent
TUNE = sorted((ROOT / "sweeps").glob("tune_*.yaml"))


def _res(values, goal="min", status="FINISHED"):
    return [SeedResult(s, f"r{s}", status, [{"m": 9.0}, {"m": v}], metric="m", goal=goal) for s, v in enumerate(values)]


def test_objective_is_the_mean_final_metric_signed_by_its_goal():
    assert objective(_res([0.2, 0.4])) == pytest.approx(0.3)
    assert objective(_res([1.0, 2.0], goal="max")) == pytest.approx(-1.5)  # the sweeper minimizes
    failed = _res([0.2, 0.4])
    failed[1].status = "FAILED"
    assert objective(failed) == float("inf")  # a crashed setting ranks last
    assert objective(_res([0.2, float("nan")])) == float("inf")
    assert objective([SeedResult(0, "r", "FINISHED", [], metric="m")]) == float("inf")
    assert objective([]) == float("inf")


@pytest.mark.parametrize("path", TUNE, ids=lambda p: p.stem)
def test_tune_configs_search_keys_that_exist(path):
    """Each tune config names a preset, and every searched key exists in the composed config of
    that preset (a typo would otherwise add a new, unused key through the sweeper)."""
    cfg = yaml.safe_load(path.read_text())
    preset = next(d["/preset"] for d in cfg["defaults"] if isinstance(d, dict) and "/preset" in d)
    resolved = OmegaConf.create(OmegaConf.to_container(compose([f"+preset={preset}"]), resolve=True))
    params = cfg["hydra"]["sweeper"]["params"]
    assert params
    for key in params:
        assert OmegaConf.select(resolved, key) is not None, f"{path.name}: {key} not in +preset={preset}"
    assert "tune/common" in cfg["defaults"]  # the shared budget, objective and sampler
    common = yaml.safe_load((ROOT / "sweeps/tune/common.yaml").read_text())
    assert common["max_samples"] == 300 and common["seeds"] == 2  # the same budget for every method
    assert len(TUNE) >= 4  # ours (kl_step), REPS, RWR, CEM


def _study(tmp_path, config: str, *overrides: str) -> tuple[dict, MlflowClient, str]:
    """A real two-trial Optuna study of sweeps/<config>.yaml on reach2d (1 seed, 2 iterations):
    (its optimization_results.yaml, a client of its store, the experiment id)."""
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "-m", "--config-dir", str(ROOT / "sweeps"),
                        "--config-name", config, "task=reach2d", "seeds=1", *overrides, "iterations=2",
                        "hydra.sweeper.n_trials=2", f"output_root={tmp_path}"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    algo = yaml.safe_load((ROOT / "sweeps" / f"{config}.yaml").read_text())["defaults"][1]["/preset"]
    name = {"gmm5": "lqr", "mdgps_gmm5": "mdgps"}[algo]
    best = yaml.safe_load((tmp_path / f"multirun/tune/reach2d-{name}/optimization_results.yaml").read_text())
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    return best, client, client.get_experiment_by_name("gpsexp").experiment_id


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
                    reason="hydra-optuna-sweeper not installed (pip install -e '.[tune]')")
def test_optuna_sweep_on_reach2d_finds_the_better_trial(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"OMP_NUM_THREADS": "1"}
    best, client, eid = _study(tmp_path, "tune_lqr", "max_samples=10")
    exp = client.get_experiment(eid)
    parents = [r for r in client.search_runs([exp.experiment_id], "tags.sweep = 'tune'")
               if "mlflow.parentRunId" not in r.data.tags]
    assert len(parents) == 2 and all(r.info.status == "FINISHED" for r in parents)
    assert all(r.data.tags.get("figure") == "none" for r in parents)  # kept out of the figures
    finals = {}
    for r in parents:
        (child,) = client.search_runs([exp.experiment_id], f"tags.mlflow.parentRunId = '{r.info.run_id}'")
        hist = client.get_metric_history(child.info.run_id, "target_distance")
        finals[float(r.data.params["algo.kl_step"])] = max(hist, key=lambda m: m.step).value
    assert len(set(finals)) == 2  # two different step sizes were tried
    assert best["best_value"] == pytest.approx(min(finals.values()), rel=1e-12)
    assert best["best_params"]["algo.kl_step"] == pytest.approx(min(finals, key=finals.get))
    assert np.isfinite(best["best_value"])

    # the default at the same budget (the tune config without -m, tag variant=default), then the
    # report's tuning table from the store: both trials and the default, the best one marked
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "--config-dir", str(ROOT / "sweeps"),
                        "--config-name", "tune_lqr", "task=reach2d", "seeds=1", "max_samples=10", "iterations=2",
                        f"output_root={tmp_path}", "+tags.variant=default"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    from gpsexp import report

    report.main(["figure=tuning", "output_root=" + str(tmp_path), "out=" + str(tmp_path / "rep")])
    rows = list(csv.DictReader((tmp_path / "rep/tuning_table.csv").open()))
    assert len(rows) == 3 and {r["parameter"] for r in rows} == {"algo.kl_step"}
    (dflt,) = [r for r in rows if r["role"] == "default"]
    assert float(dflt["value"]) == pytest.approx(0.2)  # conf/algo/lqr.yaml's kl_step
    (b,) = [r for r in rows if r["best"] == "True"]
    assert float(b["value"]) == pytest.approx(best["best_params"]["algo.kl_step"])
    assert float(b["final"]) == pytest.approx(best["best_value"], rel=1e-12)
    for r in rows:
        if r["role"] == "trial":
            assert float(r["final"]) == pytest.approx(finals[float(r["value"])], rel=1e-12)
    md = (tmp_path / "rep/tuning_table.md").read_text().splitlines()
    assert len(md) == 3 and md[2].startswith("| reach2d | lqr, gmm, 5 samples |")
    reports = client.search_runs([exp.experiment_id], "tags.`gpsexp.role` = 'report'")
    assert len(reports) == 1
    assert {f.path for f in client.list_artifacts(reports[0].info.run_id)} >= {"tuning_table.md", "tuning_table.csv"}

    # sweeps/figure1_tuned.py turns the table into one launch per study at its best value (the
    # best trial's, or the default's where the default's final is lower)
    ft = _figure1_tuned()
    (cmd,) = ft.commands(tmp_path / "rep/tuning_table.csv", ["output_root=x"])
    assert cmd[:3] == ["gpsexp", "task=reach2d", "+preset=gmm5"]
    key, val = cmd[3].split("=")
    tuned = 0.2 if float(dflt["final"]) < best["best_value"] else best["best_params"]["algo.kl_step"]
    assert key == "algo.kl_step" and float(val) == pytest.approx(tuned)
    assert "iterations=30" in cmd and "max_samples=600" in cmd and cmd[-1] == "output_root=x"
    # the command runs (shortened by later overrides) and its runs carry the tuned tags
    run = [sys.executable, "-m", "gpsexp.cli", *cmd[1:-1], "iterations=1", "seeds=1", "render_every=0",
           f"output_root={tmp_path / 'tuned'}"]
    p = subprocess.run(run, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    tc = MlflowClient(f"sqlite:///{tmp_path}/tuned/mlflow.db")
    (parent,) = [r for r in tc.search_runs([tc.get_experiment_by_name("gpsexp").experiment_id])
                 if "mlflow.parentRunId" not in r.data.tags]
    assert {k: parent.data.tags.get(k) for k in ("figure", "sweep", "variant", "tuned")} == \
        {"figure": "1", "sweep": "figure1_tuned", "variant": "tuned", "tuned": "algo.kl_step"}
    assert float(parent.data.params["algo.kl_step"]) == pytest.approx(tuned)
    # the report's legend names the tuned value
    (la,) = report.load_launches(tc, tc.get_experiment_by_name("gpsexp").experiment_id)
    assert la.variant == f"tuned, kl_step {tuned:.3g}"
    assert report.paper_label(report.curves_of(tc, [la], log=lambda *a: None)["reach2d"][0]).endswith(f"[tuned, kl_step {tuned:.3g}] (1 seed)")
    assert parent.data.params["seed"] == "100"

    # sweeps/tune_confirm.py re-runs the best trial and the default on fresh seeds (200) into the
    # study's store; the table then pools each with its confirmation, matched by the logged value
    spec = importlib.util.spec_from_file_location("tune_confirm", ROOT / "sweeps/tune_confirm.py")
    tcm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tcm)
    confirm = tcm.commands(tmp_path / "rep/tuning_table.csv", ["seeds=1", "max_samples=10", "iterations=2",
                                                               f"output_root={tmp_path}"], top=1)
    assert len(confirm) == 2
    for cmd in confirm:
        p = subprocess.run([sys.executable, "-m", "gpsexp.cli", *cmd[1:]], capture_output=True, text=True,
                           env=env, cwd=tmp_path, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
    report.main(["figure=tuning", "output_root=" + str(tmp_path), "out=" + str(tmp_path / "rep2")])
    rows2 = list(csv.DictReader((tmp_path / "rep2/tuning_table.csv").open()))
    confirms = [r for r in rows2 if r["role"] == "confirm"]
    assert len(confirms) == 2 and len(rows2) == 5
    for c in confirms:
        (run,) = [r for r in client.search_runs([eid], f"tags.mlflow.parentRunId = '{c['parent_run']}'")]
        assert run.data.params["seed"] == "200"
        hist = client.get_metric_history(run.info.run_id, "target_distance")
        assert float(c["final"]) == pytest.approx(max(hist, key=lambda m: m.step).value, rel=1e-12)
        (orig,) = [r for r in rows2 if r["role"] != "confirm" and float(r["value"]) == pytest.approx(float(c["value"]))]
        assert int(orig["confirm_seeds"]) == 1
        assert float(orig["score"]) == pytest.approx((float(orig["final"]) + float(c["final"])) / 2, rel=1e-12)
    (b2,) = [r for r in rows2 if r["best"] == "True"]
    assert float(b2["value"]) == pytest.approx(float(b["value"]))  # the only confirmed trial
    (other,) = [r for r in rows2 if r["role"] == "trial" and r is not b2]
    assert other["score"] == "nan"  # not confirmed: out of the running


def test_objective_metric_of_a_policy_is_its_held_out_one_where_there_are_some():
    from gpsexp.runner.launch import objective_metric
    from gpsexp.tasks import make_task

    def task(name):
        return make_task(OmegaConf.to_container(compose([f"task={name}"]), resolve=True)["task"])

    holes, reach = task("peg2d_holes"), task("reach2d")
    assert objective_metric(holes) == objective_metric(holes, "task") == "target_distance"
    assert objective_metric(holes, "policy") == "test_target_distance"  # 4 held-out holes
    assert objective_metric(reach, "policy") == "policy_target_distance"  # no held-out condition
    with pytest.raises(ValueError, match=r"^objective='tests' is not allowed; allowed: task, policy$"):
        objective_metric(reach, "tests")
    from gpsexp.config import ConfigError, validate

    with pytest.raises(ConfigError, match=r"^objective='best' is not allowed: use one of task, policy$"):
        validate(compose(["objective=best"]))


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
                    reason="hydra-optuna-sweeper not installed (pip install -e '.[tune]')")
def test_figure2_study_minimizes_the_policy_metric(tmp_path):
    """A real two-trial study of sweeps/tune_mdgps.yaml (objective=policy) on reach2d: the best
    value is the lower of the trials' final noise-free policy metrics (policy_target_distance: no
    held-out condition), not the samples' target_distance, and the tuning table reads the same."""
    best, client, eid = _study(tmp_path, "tune_mdgps")
    exp = client.get_experiment(eid)
    finals, sample_finals = {}, {}
    for r in client.search_runs([exp.experiment_id], "tags.sweep = 'tune'"):
        if "mlflow.parentRunId" in r.data.tags:
            continue
        assert r.data.params["objective"] == "policy" and r.data.params["max_samples"] == "600"
        (child,) = client.search_runs([exp.experiment_id], f"tags.mlflow.parentRunId = '{r.info.run_id}'")
        last = lambda key: max(client.get_metric_history(child.info.run_id, key), key=lambda m: m.step).value  # noqa: E731
        finals[float(r.data.params["algo.kl_step"])] = last("policy_target_distance")
        sample_finals[float(r.data.params["algo.kl_step"])] = last("target_distance")
    assert len(finals) == 2
    assert finals != sample_finals  # the two metrics differ, so the check below can tell them apart
    assert best["best_value"] == pytest.approx(min(finals.values()), rel=1e-12)
    from gpsexp import report

    report.main(["figure=tuning", "output_root=" + str(tmp_path), "out=" + str(tmp_path / "rep")])
    rows = list(csv.DictReader((tmp_path / "rep/tuning_table.csv").open()))
    assert len(rows) == 2 and {r["metric"] for r in rows} == {"policy_target_distance"}
    for r in rows:
        assert float(r["final"]) == pytest.approx(finals[float(r["value"])], rel=1e-12)
    # the tuned launch for Figure 2 (sweeps/figure1_tuned.py --figure 2); Figure 1 has no such study
    ft = _figure1_tuned()
    (cmd,) = ft.commands(tmp_path / "rep/tuning_table.csv", [], figure=2)
    assert cmd[:3] == ["gpsexp", "task=reach2d", "+preset=mdgps_gmm5"]
    assert float(cmd[3].split("=")[1]) == pytest.approx(best["best_params"]["algo.kl_step"])
    assert "+tags.tuned=algo.kl_step" in cmd and "+tags.figure=2" in cmd and "+tags.sweep=figure2_tuned" in cmd and "render_every=5" in cmd
    with pytest.raises(SystemExit, match="no best trial of Figure 1's methods"):
        ft.commands(tmp_path / "rep/tuning_table.csv", [], figure=1)


def _figure1_tuned():
    spec = importlib.util.spec_from_file_location("figure1_tuned", ROOT / "sweeps/figure1_tuned.py")
    ft = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ft)
    return ft


def test_tuned_value_is_the_better_of_the_best_trial_and_the_default(tmp_path):
    """sweeps/figure1_tuned.py on a hand-written tuning table: a study whose best trial beats its
    default runs the trial's value (and, with --defaults, the default on the same held-out seeds);
    one whose default beats or ties every trial runs the default once; a goal of max (the swimmer's
    distance) ranks the larger final first; a study without a default launch runs its best trial
    (and the preset's default beside it)."""
    head = "task,method,prior,samples,parameter,value,role,best,metric,goal,final,final_std,seeds,parent_run"
    rows = ["peg2d_holes,rwr_nn,,20,algo.beta,1.0,default,False,test_target_distance,min,0.96,0,2,a",
            "peg2d_holes,rwr_nn,,20,algo.beta,6.07,trial,True,test_target_distance,min,0.64,0,2,b",
            "peg2d_holes,rwr_nn,,20,algo.beta,2.69,trial,False,test_target_distance,min,0.89,0,2,c",
            "peg2d_holes,cem_nn,,20,algo.elite_fraction,0.2,default,False,test_target_distance,min,0.954,0,2,d",
            "peg2d_holes,cem_nn,,20,algo.elite_fraction,0.27,trial,True,test_target_distance,min,0.960,0,2,e",
            "swimmer,mdgps,gmm,5,algo.kl_step,1.0,default,False,policy_distance_travelled,max,0.30,0,2,f",
            "swimmer,mdgps,gmm,5,algo.kl_step,2.5,trial,True,policy_distance_travelled,max,0.20,0,2,g",
            "swimmer,cem_nn,,20,algo.elite_fraction,0.4,trial,True,policy_distance_travelled,max,0.5,0,2,h",
            "swimmer,lqr,gmm,5,algo.kl_step,3.0,trial,True,distance_travelled,max,2.0,0,2,i",  # a Figure 1 study
            # a tie (every walker trial fell: 0 m) keeps the default
            "walker,rwr_nn,,20,algo.beta,1.0,default,False,policy_distance_travelled,max,0.0,0,2,j",
            "walker,rwr_nn,,20,algo.beta,1.25,trial,True,policy_distance_travelled,max,0.0,0,2,k"]
    table = tmp_path / "tuning_table.csv"
    table.write_text("\n".join([head, *rows]) + "\n")
    ft = _figure1_tuned()
    picked = {(r["task"], r["method"]): (r["value"], r["role"], d is not None) for r, d in ft.tuned_rows(table, 2)}
    assert picked == {("peg2d_holes", "rwr_nn"): ("6.07", "trial", True),
                      ("peg2d_holes", "cem_nn"): ("0.2", "default", True),
                      ("swimmer", "mdgps"): ("1.0", "default", True),
                      ("swimmer", "cem_nn"): ("0.4", "trial", False),
                      ("walker", "rwr_nn"): ("1.0", "default", True)}
    cmds = [" ".join(c) for c in ft.commands(table, ["output_root=x"], figure=2, defaults=True)]
    budget = ("seed=100 seeds=2 iterations=30 max_samples=600 render_every=5 +tags.figure=2 "
              "+tags.sweep=figure2_tuned")
    assert cmds == [
        f"gpsexp task=peg2d_holes +preset=rwr_nn20 algo.beta=6.07 {budget} +tags.variant=tuned +tags.tuned=algo.beta output_root=x",
        f"gpsexp task=peg2d_holes +preset=rwr_nn20 {budget} +tags.variant=default_heldout +tags.tuned=algo.beta output_root=x",
        f"gpsexp task=peg2d_holes +preset=cem_nn20 algo.elite_fraction=0.2 {budget} +tags.variant=tuned +tags.tuned=algo.elite_fraction output_root=x",
        f"gpsexp task=swimmer +preset=mdgps_gmm5 algo.kl_step=1.0 {budget} +tags.variant=tuned +tags.tuned=algo.kl_step output_root=x",
        f"gpsexp task=swimmer +preset=cem_nn20 algo.elite_fraction=0.4 {budget} +tags.variant=tuned +tags.tuned=algo.elite_fraction output_root=x",
        f"gpsexp task=swimmer +preset=cem_nn20 {budget} +tags.variant=default_heldout +tags.tuned=algo.elite_fraction output_root=x",
        f"gpsexp task=walker +preset=rwr_nn20 algo.beta=1.0 {budget} +tags.variant=tuned +tags.tuned=algo.beta output_root=x"]
    assert len(ft.commands(table, [], figure=2)) == 5  # without --defaults: the tuned launches only
    (lqr,) = ft.commands(table, [], figure=1)
    assert lqr[:4] == ["gpsexp", "task=swimmer", "+preset=gmm5", "algo.kl_step=3.0"]
    # the legend's variant text: the tag, and with the tag `tuned` the parameter's value
    from gpsexp.report import variant_of

    assert variant_of({"variant": "tuned", "tuned": "algo.beta"}, {"algo.beta": "6.074996073425697"}, {}) == \
        "tuned, beta 6.07"
    assert variant_of({"variant": "default_heldout", "tuned": "algo.beta"}, {}, {"algo.beta": "1.0"}) == \
        "default_heldout, beta 1"
    assert variant_of({"variant": "tuned", "tuned": "algo.policy"}, {"algo.policy": "nn"}, {}) == "tuned, policy nn"
    assert variant_of({"variant": "tuned", "tuned": "algo.gone"}, {}, {}) == "tuned, algo.gone"
    assert variant_of({"variant": "tuned"}, {}, {}) == "tuned"
    assert variant_of({"tuned": "algo.beta"}, {"algo.beta": "2"}, {}) is None


def _launch(run: str, value: float, finals: list[float], variant: str | None, start: int, goal: str = "min"):
    """A report.Launch of a tuning study on peg2d_holes (rwr_nn, algo.beta = value) whose seeds end at
    ``finals`` (its only logged step)."""
    from types import SimpleNamespace

    from gpsexp.report import Launch

    metric = "test_target_distance" if goal == "min" else "policy_distance_travelled"
    seeds = [SimpleNamespace(info=SimpleNamespace(status="FINISHED", run_id=f"{run}{i}")) for i in range(len(finals))]
    hist = {s.info.run_id: {"samples": {3: 80.0}, metric: {3: f}} for s, f in zip(seeds, finals)}
    return Launch(parent_run=run, task="peg2d_holes", algo="rwr", method="rwr_nn", prior="gmm", window=None,
                  samples=20, metric=metric, goal=goal, seeds_total=len(finals), start_time=start,
                  seed_runs=seeds, hist=hist, variant=variant, variant_tag=variant, sweep="tune",
                  params={"algo.beta": repr(value), "seed": "200" if variant == "confirm" else "0"})


def test_confirmation_on_fresh_seeds_ranks_the_study_by_the_pooled_value():
    """gpsexp.tuning: a study's trials and default are ranked by their value pooled over the study's
    and the confirmation's seeds once it has confirmation launches (tag variant=confirm, the same
    value), and a row without one does not compete; the lucky trial of the study (best on its 2
    seeds, bad on the fresh ones) loses to the steadier one, and sweeps/figure1_tuned.py then runs
    the pooled winner, or the default where it pools better."""
    from gpsexp import tuning

    study = [_launch("d", 1.0, [0.90, 0.92], "default", 0), _launch("a", 6.07, [0.30, 0.80], None, 1),
             _launch("b", 2.69, [0.60, 0.62], None, 2), _launch("c", 0.5, [0.95, 0.97], None, 3)]
    rows = tuning.tuning_rows(study)
    assert [r["value"] for r in rows if r["best"]] == ["6.07"]  # unconfirmed: the study's best
    assert all(r["score"] == r["final"] for r in rows)
    assert {r["value"] for r in tuning.confirm_candidates(rows, 2)} == {"1.0", "6.07", "2.69"}
    assert [r["value"] for r in tuning.confirm_candidates(rows, 1)] == ["1.0", "6.07"]
    with pytest.raises(ValueError, match="k=0"):
        tuning.confirm_candidates(rows, 0)

    # the confirmations of 6.07 (lucky: 0.90 and 0.94 on the fresh seeds), 2.69 and the default
    # (the value as the command line gives it: 6.07 == "6.07", 1 == "1.0")
    confirmed = study + [_launch("A", 6.07, [0.90, 0.94], "confirm", 4), _launch("B", 2.69, [0.58, 0.70], "confirm", 5),
                         _launch("D", 1, [0.88, 0.90], "confirm", 6)]
    rows = tuning.tuning_rows(confirmed)
    by = {(r["role"], r["value"]): r for r in rows}
    assert [r["role"] for r in rows] == ["default", "trial", "trial", "trial", "confirm", "confirm", "confirm"]
    a, b = by["trial", "6.07"], by["trial", "2.69"]
    assert a["score"] == pytest.approx((0.30 + 0.80 + 0.90 + 0.94) / 4)
    assert a["confirm_final"] == pytest.approx(0.92) and a["confirm_seeds"] == 2
    assert b["score"] == pytest.approx((0.60 + 0.62 + 0.58 + 0.70) / 4)
    assert np.isnan(by["trial", "0.5"]["score"]) and by["trial", "0.5"]["confirm_seeds"] == 0
    assert [r["value"] for r in rows if r["best"]] == ["2.69"]
    assert by["default", "1.0"]["score"] == pytest.approx((0.90 + 0.92 + 0.88 + 0.90) / 4)
    md = tuning.tuning_markdown(rows).splitlines()[2]
    assert "2.69: 0.6100 ± 0.0100 (fresh seeds: 0.6400; pooled: 0.6250)" in md
    assert "(fresh seeds: 0.8900; pooled: 0.9000)" in md  # the default's

    # figure1_tuned.py on the table written from these rows runs the pooled winner, 2.69
    import tempfile

    from gpsexp.tracking import csv_text

    ft = _figure1_tuned()
    with tempfile.TemporaryDirectory() as d:
        table = Path(d) / "tuning_table.csv"
        table.write_text(csv_text(rows))
        ((tuned, _),) = ft.tuned_rows(table, 2)
        assert (tuned["value"], tuned["role"]) == ("2.69", "trial")
        # a default that pools better than every confirmed trial is kept, though its study value lost
        rows2 = tuning.tuning_rows(confirmed[:-1] + [_launch("D", 1.0, [0.20, 0.30], "confirm", 6)])
        table.write_text(csv_text(rows2))
        ((tuned, _),) = ft.tuned_rows(table, 2)
        assert (tuned["value"], tuned["role"]) == ("1.0", "default")


def test_tune_confirm_runs_the_top_trials_and_the_default_on_fresh_seeds(tmp_path):
    """sweeps/tune_confirm.py's commands: per study its --top best trials by their study value
    (largest first for a maximized metric) and its default, each with the study's own config at
    that value on the confirmation seeds; a bad --top, --task or table is a one-line error."""
    spec = importlib.util.spec_from_file_location("tune_confirm", ROOT / "sweeps/tune_confirm.py")
    tc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tc)
    head = "task,method,prior,samples,parameter,value,role,best,metric,goal,final,final_std,seeds,parent_run"
    rows = ["peg2d_holes,rwr_nn,,20,algo.beta,1.0,default,False,test_target_distance,min,0.96,0,2,a",
            "peg2d_holes,rwr_nn,,20,algo.beta,0.5,trial,False,test_target_distance,min,0.97,0,2,b",
            "peg2d_holes,rwr_nn,,20,algo.beta,2.69,trial,False,test_target_distance,min,0.89,0,2,c",
            "peg2d_holes,rwr_nn,,20,algo.beta,6.07,trial,True,test_target_distance,min,0.64,0,2,d",
            "swimmer,mdgps,gmm,5,algo.kl_step,1.0,default,False,policy_distance_travelled,max,0.04,0,2,e",
            "swimmer,mdgps,gmm,5,algo.kl_step,0.3,trial,False,policy_distance_travelled,max,0.20,0,2,f",
            "swimmer,mdgps,gmm,5,algo.kl_step,6.07,trial,True,policy_distance_travelled,max,0.51,0,2,g",
            "swimmer,mdgps,gmm,5,algo.kl_step,6.07,confirm,False,policy_distance_travelled,max,0.30,0,2,h"]
    table = tmp_path / "tuning_table.csv"
    table.write_text("\n".join([head, *rows]) + "\n")
    cmds = [" ".join(c[5:]) for c in tc.commands(table, ["output_root=x"], top=2)]
    assert cmds == ["task=peg2d_holes seed=200 +tags.variant=confirm output_root=x",
                    "task=peg2d_holes algo.beta=2.69 seed=200 +tags.variant=confirm output_root=x",
                    "task=peg2d_holes algo.beta=6.07 seed=200 +tags.variant=confirm output_root=x",
                    "task=swimmer seed=200 +tags.variant=confirm output_root=x",
                    "task=swimmer algo.kl_step=0.3 seed=200 +tags.variant=confirm output_root=x",
                    "task=swimmer algo.kl_step=6.07 seed=200 +tags.variant=confirm output_root=x"]
    configs = [c[4] for c in tc.commands(table, [], top=1, seed=300)]
    assert configs == ["tune_rwr_nn", "tune_rwr_nn", "tune_mdgps", "tune_mdgps"]
    assert all(c[1:3] == ["--config-dir", str(ROOT / "sweeps")] for c in tc.commands(table, [], top=1))
    assert [c[-2] for c in tc.commands(table, [], top=1, seed=300)] == ["seed=300"] * 4
    assert len(tc.commands(table, [], top=1, tasks=["swimmer"])) == 2
    assert len(tc.commands(table, [], top=5, methods=["rwr_nn"])) == 4
    for argv, msg in (([str(table), "--top", "0"], "--top 0"), ([str(table), "--task", "octopus"], "--task octopus"),
                      ([str(table), "--seed", "-1"], "--seed -1"), ([str(tmp_path / "none.csv")], "is not a file")):
        with pytest.raises(SystemExit, match=msg):
            tc.main([*argv, "--dry-run"])


def test_a_maximized_study_marks_its_highest_trial_best():
    """A study of a maximized metric (distance travelled): the best trial is the one with the
    highest final, and the tuned-launch picker takes it (independent of goal_sign's wiring: the
    values are chosen so that minimizing would pick another trial)."""
    from gpsexp import tuning

    study = [_launch("d", 1.0, [1.0, 1.2], "default", 0, goal="max"), _launch("a", 2.0, [3.0, 3.2], None, 1, goal="max"),
             _launch("b", 0.5, [0.2, 0.1], None, 2, goal="max"), _launch("c", 4.0, [2.0, 2.2], None, 3, goal="max")]
    rows = tuning.tuning_rows(study)
    best = [r for r in rows if r["best"]]
    assert [r["value"] for r in best] == ["2.0"] and best[0]["final"] == pytest.approx(3.1)
    assert max((r for r in rows if r["role"] == "trial"), key=lambda r: r["final"]) is best[0]
