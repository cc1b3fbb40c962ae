"""The paper's sweeps (sweeps/*.yaml with the conf/preset methods), the max_samples stop rule, a
refused job inside a multirun, and an interrupted sweep that is started again with resume=true."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from mlflow.tracking import MlflowClient

import gpsexp.config  # noqa: F401  (registers the schema's groups, algo/ and prior/, with Hydra)
from gpsexp.paths import conf_dir
from tests.mlflow_server import clean_env as _env

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"

# preset -> (algo, prior, samples): what each line of the figures is
FIG1 = {"gmm5": ("lqr", "gmm", 5), "none20": ("lqr", "none", 20), "reps20": ("reps", "none", 20),
        "reps100": ("reps", "none", 100), "reps_pseudo": ("reps_pseudo", "none", 20),
        "rwr20": ("rwr", "none", 20), "rwr100": ("rwr", "none", 100), "cem20": ("cem", "none", 20),
        "cem100": ("cem", "none", 100), "pilco5": ("pilco", "none", 5), "ilqg": ("ilqg", "none", 1)}

FIG2 = {"gps_gmm5": ("gps", "gmm", 5), "gps_none20": ("gps", "none", 20), "mdgps_gmm5": ("mdgps", "gmm", 5),
        "mdgps_none20": ("mdgps", "none", 20), "rwr_nn20": ("rwr_nn", "none", 20),
        "rwr_nn100": ("rwr_nn", "none", 100), "cem_nn20": ("cem_nn", "none", 20),
        "cem_nn100": ("cem_nn", "none", 100)}
# the full Figure 2 grid: ours without a prior at the paper's samples per iteration of each task
# (task.samples_defaults.none: the walker 40, the others 20)
FIG2_FULL = {k: v for k, v in FIG2.items() if not k.endswith("_none20")} | {
    "gps_none": ("gps", "none", {"walker": 40}), "mdgps_none": ("mdgps", "none", {"walker": 40})}


def _expected(methods: dict, preset: str, task: str) -> tuple:
    """(algo, prior, samples) of a preset on a task: samples is a number, or {task: samples} (20 elsewhere)."""
    algo, prior, samples = methods[preset]
    return algo, prior, samples.get(task, 20) if isinstance(samples, dict) else samples


def _cli(args, **kw):
    return subprocess.run([sys.executable, "-m", "gpsexp.cli", *args], capture_output=True, text=True,
                          env=_env(), timeout=900, **kw)


def _runs(uri):
    c = MlflowClient(uri)
    exp = c.get_experiment_by_name("gpsexp")
    runs = c.search_runs([exp.experiment_id])
    return (c, [r for r in runs if r.data.tags.get("gpsexp.role") == "parent"],
            [r for r in runs if r.data.tags.get("gpsexp.role") == "seed"])


def _sweep_jobs(name: str) -> list[dict]:
    """The composed config of every job of a sweep file (the sweeper's grid expanded)."""
    import itertools

    from omegaconf import OmegaConf

    GlobalHydra.instance().clear()
    search = [f"hydra.searchpath=[file://{conf_dir()}]"]  # what --config-dir adds to the package's
    with initialize_config_dir(config_dir=str(SWEEPS), version_base="1.3"):
        base = compose(config_name=name, overrides=search, return_hydra_config=True)
        params = {k: str(v).split(",") for k, v in base.hydra.sweeper.params.items()}
        # one composition per job: the grid is the product of the axes (BasicSweeper); samples is
        # resolved (a preset may take it from the task: task.samples_defaults)
        tasks = params.pop("task")
        jobs = []
        for t in tasks:
            for combo in itertools.product(*params.values()):
                ov = [f"task={t}"] + [f"{k}={v}" for k, v in zip(params, combo)]
                dc = compose(config_name=name, overrides=search + ov)
                cfg = OmegaConf.to_container(dc, resolve=False)
                jobs.append({"overrides": ov, **cfg, "samples": dc.samples})
    GlobalHydra.instance().clear()
    return jobs


@pytest.mark.parametrize("name,presets,seeds", [
    ("figure1", set(FIG1), 3), ("figure1_budget", set(FIG1) - {"pilco5"}, 2),
    ("figure2", set(FIG2_FULL), 3), ("figure2_budget", set(FIG2) - {"gps_none20", "mdgps_none20"}, 2)])
def test_figure_sweeps_are_the_papers_grids(name, presets, seeds):
    """Every task x method of Figures 1 and 2, each method with its algo, prior and sample count
    (ours without a prior in Figure 2: the walker's 40, the paper's); the budget variants drop the
    slowest methods and have fewer seeds; iLQG runs one seed."""
    figure = name[len("figure")]
    methods, tasks = (FIG1, ("peg2d", "peg3d", "octopus", "swimmer")) if figure == "1" else \
        ({**FIG2, **FIG2_FULL}, ("peg2d_holes", "peg3d_holes", "swimmer", "walker"))
    jobs = _sweep_jobs(name)
    seen = {}
    for j in jobs:
        preset = next(o.split("=", 1)[1] for o in j["overrides"] if o.startswith("+preset="))
        seen.setdefault(j["task"]["name"], set()).add(preset)
        assert (j["algo"]["name"], j["prior"]["name"], j["samples"]) == _expected(methods, preset, j["task"]["name"]), preset
        assert j["seeds"] == (1 if preset == "ilqg" else seeds)
        assert j["tags"]["figure"] == figure and j["tags"]["sweep"] == name
    assert seen == {t: presets for t in tasks}


def test_presets_compose_with_the_package_config():
    """Every preset composes with the package's own config (gpsexp +preset=<name>)."""
    GlobalHydra.instance().clear()
    names = sorted(p.stem for p in (conf_dir() / "preset").glob("*.yaml"))
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        for n in names:
            cfg = compose(config_name="config", overrides=[f"+preset={n}"])
            assert cfg.samples >= 1 and cfg.algo.name and cfg.prior.name in ("gmm", "none", "window"), n
    GlobalHydra.instance().clear()
    assert {"gmm5", "none20", *FIG1, *FIG2, *FIG2_FULL} <= set(names)


def test_max_samples_stops_each_seed_at_the_sample_budget(tmp_path):
    """samples=3, max_samples=7: the seed stops after the iteration that reaches 9 >= 7 samples
    (iterations=10 is only the cap), FINISHED, with a checkpoint of its last iteration."""
    p = _cli(["task=reach2d", "samples=3", "seeds=1", "iterations=10", "max_samples=7", "render_every=0",
              f"output_root={tmp_path}"])
    assert p.returncode == 0, p.stderr[-3000:]
    c, parents, (child,) = _runs(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp_id = c.get_experiment_by_name("gpsexp").experiment_id  # the summary links the runs table itself
    assert f"/#/experiments/{exp_id}/runs?workflowType=machine_learning" in p.stdout + p.stderr
    hist = sorted(c.get_metric_history(child.info.run_id, "samples"), key=lambda m: m.step)
    assert [(m.step, m.value) for m in hist] == [(1, 3.0), (2, 6.0), (3, 9.0)]
    assert child.info.status == "FINISHED" and parents[0].info.status == "FINISHED"
    arts = {a.path for a in c.list_artifacts(child.info.run_id, "checkpoints")}
    assert "checkpoints/iter_0003.ckpt" in arts


@pytest.mark.parametrize("bad", ["max_samples=0", "max_samples=-5", "max_samples=abc"])
def test_bad_max_samples_is_one_line(tmp_path, bad):
    p = _cli(["task=reach2d", bad, f"output_root={tmp_path}"])
    assert p.returncode == 2
    assert p.stderr.strip().startswith("gpsexp: error:") and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "max_samples" in p.stderr


def test_budget_sweep_runs_every_method(tmp_path):
    """The budget Figure 1 sweep end to end on the cheapest task: one parent run per method with
    the method's algo, prior and sample count, each FINISHED; the summary lists every job."""
    p = _cli(["-m", "--config-dir", str(SWEEPS), "--config-name", "figure1_budget",
              "hydra.sweeper.params.task=reach2d", "iterations=1", "seeds=1", "render_every=0",
              f"output_root={tmp_path}"])
    assert p.returncode == 0, p.stderr[-3000:]
    _, parents, children = _runs(f"sqlite:///{tmp_path / 'mlflow.db'}")
    got = sorted((r.data.tags["algo"], r.data.tags["prior"], int(r.data.tags["samples"])) for r in parents)
    assert got == sorted(v for k, v in FIG1.items() if k != "pilco5")
    assert all(r.info.status == "FINISHED" for r in parents + children) and len(children) == len(parents)
    assert all(r.data.tags.get("sweep") == "figure1_budget" for r in parents)
    rows = (tmp_path / "multirun" / "figure1_budget" / "summary.txt").read_text().splitlines()
    assert sum("reach2d" in ln and "1/1" in ln for ln in rows) == len(FIG1) - 1


def test_a_refused_job_does_not_stop_the_multirun(tmp_path):
    """PILCO refuses the octopus (state too large): that job is printed once and listed REFUSED,
    the next job still runs to the end, and the multirun exits 1."""
    p = _cli(["-m", "task=octopus,reach2d", "algo=pilco", "iterations=1", "seeds=1", "samples=1",
              "algo.gp_points=20", "algo.policy_maxiter=2", "algo.gp_maxiter=5", "render_every=0",
              f"output_root={tmp_path}"])
    assert p.returncode == 1, p.stderr[-3000:]
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("gpsexp: error:")]
    assert len(errors) == 1 and "octopus" in errors[0] and "max_state_dim" in errors[0], p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    _, parents, children = _runs(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert [r.data.tags["task"] for r in parents] == ["reach2d"] and parents[0].info.status == "FINISHED"
    assert "REFUSED" in p.stdout and "max_state_dim" in p.stdout


def _steps(c, run_id, key="samples"):
    return sorted(m.step for m in c.get_metric_history(run_id, key))


def test_an_interrupted_sweep_started_again_skips_finished_jobs_and_resumes_the_other(tmp_path):
    """A two-job sweep is killed (SIGKILL to its process group) inside its second job; the same
    command with resume=true skips the finished first job (no new runs, no new steps), resumes
    the second from its checkpoint into the same runs, and every iteration of both is logged once."""
    iters = 40
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = ["-m", "task=reach2d", "samples=3", "prior=gmm,none", "seeds=1", f"iterations={iters}",
            "render_every=0", f"output_root={tmp_path}"]
    proc = subprocess.Popen([sys.executable, "-m", "gpsexp.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=_env(), start_new_session=True)
    try:
        t0 = time.time()
        while True:  # until the second job's seed has logged step 3
            assert proc.poll() is None, f"the sweep ended before it was killed: {proc.stderr.read().decode()[-2000:]}"
            assert time.time() - t0 < 600, "timed out waiting for the second job"
            if not (tmp_path / "mlflow.db").exists():  # the sweep creates the store: do not race it
                time.sleep(0.2)
                continue
            try:
                c, parents, children = _runs(uri)
                second = [r for r in children if r.data.tags["prior"] == "none"]
                if second and 3 in _steps(c, second[0].info.run_id):
                    break
            except Exception:
                pass
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    c, parents, children = _runs(uri)
    by_prior = {r.data.tags["prior"]: r for r in children}
    # (what the sweep printed: it failed twice under load when this test's client created the
    # store while the sweep did, before tracking.init_store waited for a store being created)
    out = proc.stdout.read().decode()[-2000:] + proc.stderr.read().decode()[-3000:]
    assert set(by_prior) == {"gmm", "none"}, ({k: r.info.status for k, r in by_prior.items()}, out)
    assert by_prior["gmm"].info.status == "FINISHED" and by_prior["none"].info.status == "RUNNING"
    first_steps = _steps(c, by_prior["gmm"].info.run_id)
    assert first_steps == list(range(1, iters + 1))

    p = _cli([*args, "resume=true"])
    assert p.returncode == 0, p.stderr[-3000:]
    assert "has finished; nothing to do" in p.stdout + p.stderr
    c, parents2, children2 = _runs(uri)
    assert sorted(r.info.run_id for r in parents2) == sorted(r.info.run_id for r in parents)  # no new runs
    assert sorted(r.info.run_id for r in children2) == sorted(r.info.run_id for r in children)
    for r in parents2 + children2:
        assert r.info.status == "FINISHED", (r.data.tags["prior"], r.info.status)
    for r in children2:
        for key in ("samples", "target_distance", "cost"):
            assert _steps(c, r.info.run_id, key) == list(range(1, iters + 1)), (r.data.tags["prior"], key)
    summary = max((tmp_path / "multirun").glob("*/*/summary.txt"), key=lambda f: f.stat().st_mtime)
    rows = [ln for ln in summary.read_text().splitlines() if "reach2d" in ln]  # the rerun's: both jobs
    assert len(rows) == 2 and all("1/1" in ln for ln in rows), rows
    results = [json.loads(f.read_text()) for f in summary.parent.glob("*/gpsexp_result.json")]
    assert [r["status"] for r in results] == ["FINISHED", "FINISHED"]
