"""Bad input stops before any work with one clear line naming the value and what is allowed."""
import pytest

from gpsexp import cli


@pytest.mark.parametrize(
    "override, expected",
    [
        ("task=nope", r"unknown task 'nope'; allowed: .*peg2d.*reach2d"),
        ("algo=xyz", r"unknown algo 'xyz'; allowed: .*lqr"),
        ("prior=foo", r"unknown prior 'foo'; allowed: gmm, none, window"),
        ("samples=0", r"samples=0 is not allowed: use an integer >= 1"),
        ("samples=-3", r"samples=-3 is not allowed"),
        ("samples=abc", r"samples='abc' is not allowed"),
        ("iterations=0", r"iterations=0 is not allowed: use an integer >= 1"),
        ("seeds=0", r"seeds=0 is not allowed"),
        ("sampels=5", r"unknown config key 'sampels'; did you mean 'samples'\?"),
        ("algo.kl_stpe=1", r"unknown config key 'algo.kl_stpe'; did you mean 'algo.kl_step'\?"),
        ("algo.kl_step=-1", r"algo.kl_step=-1.0 is not allowed: use a number > 0"),
        ("algo.kl_step=nan", r"algo.kl_step=nan is not allowed: use a number > 0"),
        ("tags=3", r"^gpsexp: error: tags is not allowed: use a mapping"),
        ("tags={study: x}", r"config key 'tags' cannot be set this way: it is a mapping; set one entry per "
                            r"override, \+tags.<name>=<value>"),
        ("algo=nan", r"algo=nan is not allowed: algo is one of cem, cem_nn, gps, "),
        ("+preset=gmm50", r"unknown preset 'gmm50'; allowed: cem100, .*gmm5, "),
        ("algo.policy.hidden=[0]", r"unknown config key 'algo.policy' \(a key of algo=gps, algo=mdgps, algo=reps and 5 more\) \(keys of algo: eta_max, "),
        ("algo.noise_renormalize=3", r"algo.noise_renormalize=3 is not allowed: use true or false"),
        ("task.conditions=[]", r"task.conditions=\[\] is not allowed: use a non-empty list"),
        ("tracking_uri=http://127.0.0.1:9", r"tracking URI http://127.0.0.1:9 is unreachable"),
        ("tracking_uri=ftp://x", r"unknown scheme"),
        ("task.T=abc", r"task.T='abc' is not allowed"),
    ],
)
def test_bad_input_one_line(override, expected, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["task=reach2d", override, f"output_root={tmp_path}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("gpsexp: error: ")
    import re

    assert re.search(expected, err), err
    assert not (tmp_path / "mlflow.db").exists()  # stopped before any work


def test_bad_value_inside_multirun_sweep(capsys, tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["-m", "task=reach2d,nope", f"output_root={tmp_path}"])
    assert "unknown task 'nope'" in capsys.readouterr().err


def test_bad_task_parameter_is_reported(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["task=reach2d", "+task.bogus=1", f"output_root={tmp_path}"])
    assert exc.value.code == 2
    assert "unknown config key 'task.bogus' (keys of task: T, actions," in capsys.readouterr().err


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["prior=none", "prior.window=-1"], r"prior.window=-1 is not allowed: use an integer >= 0"),
        (["prior=none", "+prior.strength=2"], r"unknown config key 'prior.strength' \(a key of prior=gmm, prior=window\) \(keys of prior: name, window\)"),
        (["prior=window", "+prior.bogus=1"], r"unknown config key 'prior.bogus' \(keys of prior: max_trajectories, name, strength, window\)"),
        (["prior=gmm", "prior.max_samples=5"], r"unknown config key 'prior.max_samples'"),
    ],
)
def test_bad_prior_parameters_fail_before_any_run(overrides, expected, capsys, tmp_path):
    import re

    with pytest.raises(SystemExit) as exc:
        cli.main(["task=reach2d", *overrides, f"output_root={tmp_path}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gpsexp: error: ") and re.search(expected, err), err
    assert not (tmp_path / "mlflow.db").exists()


def test_each_override_combination_is_composed_once(monkeypatch, capsys, tmp_path):
    """The pre-Hydra check composes every combination once (the URI check reuses those configs)."""
    from gpsexp import config

    calls = []
    real = config.compose
    monkeypatch.setattr(config, "compose", lambda overrides: calls.append(list(overrides)) or real(overrides))
    with pytest.raises(SystemExit) as exc:  # stops at the unreachable URI, after composing
        cli.main(["-m", "task=reach2d,peg2d", "prior=gmm,none", "tracking_uri=http://127.0.0.1:9",
                  f"output_root={tmp_path}"])
    assert exc.value.code == 2 and "is unreachable" in capsys.readouterr().err
    assert sorted(c[0] + " " + c[1] for c in calls) == [
        "task=peg2d prior=gmm", "task=peg2d prior=none", "task=reach2d prior=gmm", "task=reach2d prior=none"]


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["algo=gps", "algo.policy.activation=foo"], r"algo\.policy\.activation='foo' is not allowed: use one of softplus, relu, tanh"),
        (["algo=gps", "algo.policy.hidden=[0]"], r"algo\.policy\.hidden=\[0\] is not allowed"),
        (["algo=mdgps", "algo.policy.optimizer=sgd"], r"algo\.policy\.optimizer='sgd' is not allowed: use one of lbfgs, adam"),
        (["algo=gps", "algo.policy.lr=0"], r"algo\.policy\.lr=0\.0 is not allowed: use a number > 0"),
        (["algo=gps", "algo.policy.ent_reg=1.5"], r"algo\.policy\.ent_reg=1\.5 is not allowed"),
        (["algo=rwr_nn", "algo.network.init_std=-1"], r"algo\.network\.init_std=-1\.0 is not allowed"),
    ],
)
def test_nested_config_errors_name_the_full_key_before_any_task_is_built(overrides, expected, capsys, tmp_path,
                                                                         monkeypatch):
    """The network's options are checked with the config, before a task, a network or torch is
    built: the error names the whole dotted key."""
    import re

    from gpsexp import runner

    def no_build(*a, **k):
        raise AssertionError("a task was built before the config was checked")

    monkeypatch.setattr(runner.launch, "make_task", no_build)
    with pytest.raises(SystemExit) as exc:
        cli.main(["task=reach2d", *overrides, f"output_root={tmp_path}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("gpsexp: error: algo."), err
    assert re.search(expected, err), err


def test_a_failed_multirun_exits_1_and_leaves_nothing_for_the_next_call(tmp_path, capsys):
    """A multirun with a refused job exits 1 from its summary (the outcome is the exit code, not
    state kept in the process); the next, successful, call in the same process exits 0."""
    with pytest.raises(SystemExit) as exc:
        cli.main(["-m", "task=reach2d,octopus", "algo=pilco", "samples=2", "seeds=1", "iterations=1", "render_every=0",
                  "algo.gp_points=10", "algo.gp_maxiter=5", "algo.policy_maxiter=2", f"output_root={tmp_path}"])
    assert exc.value.code == 1 and "multirun summary" in capsys.readouterr().out
    try:
        cli.main(["task=reach2d", "samples=3", "seeds=1", "iterations=1", "render_every=0", f"output_root={tmp_path}"])
    except SystemExit as e:
        assert e.code in (0, None), e.code


@pytest.mark.parametrize("command", ["gpsexp", "gpsexp-eval", "gpsexp-report", "gpsexp-demo"])
def test_every_command_has_help_with_its_keys_and_defaults(command):
    """--help: rc 0, the command's keys with their defaults, and an example."""
    import subprocess
    import sys

    module = {"gpsexp": "gpsexp.cli", "gpsexp-eval": "gpsexp.evaluate", "gpsexp-report": "gpsexp.report",
              "gpsexp-demo": "gpsexp.demo"}[command]
    p = subprocess.run([sys.executable, "-c", f"import sys; from {module} import main; sys.exit(main(['--help']))"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    keys = {"gpsexp": ["samples: 5", "iterations: 20", "algo: cem, cem_nn, gps"],
            "gpsexp-eval": ["  run ", "  rollouts ", "gpsexp-eval run="],
            "gpsexp-report": ["  figure ", "  out ", "gpsexp-report figure=1"],
            "gpsexp-demo": ["  horizon ", "  tune ", "gpsexp-demo task=walker"]}[command]
    for k in keys:
        assert k in p.stdout, (k, p.stdout[:500])


GROUP_CASES = {  # group: (wrong type, unknown key, out of range), each under its option
    "top": ["samples=abc", "+sampels=5", "samples=0"],
    "algo": ["algo.kl_step=abc", "+algo.kl_stpe=1", "algo.kl_step=-1"],
    "prior": ["prior.max_trajectories=abc", "+prior.bogus=1", "prior.max_trajectories=0"],
    "policy": ["algo.policy.lr=abc", "+algo.policy.bogus=1", "algo.policy.lr=0"],
    "mechanism": ["algo.dart.scale=abc", "+algo.dart.bogus=1", "algo.dart.scale=-1"],
    "task": ["task.T=abc", "+task.bogus=1", "task.T=0"],
}
GROUP_BASE = {"top": [], "algo": [], "prior": ["prior=gmm"], "policy": ["algo=gps"], "mechanism": ["algo=gps"],
              "task": []}


@pytest.mark.parametrize("group, kind", [(g, k) for g in GROUP_CASES for k in range(3)])
def test_each_group_refuses_a_wrong_type_an_unknown_key_and_a_bad_range(group, kind, capsys, tmp_path, monkeypatch):
    """One line naming the full key, rc 2, before any task is built."""
    from gpsexp import runner

    override = GROUP_CASES[group][kind]
    key = override.lstrip("+").split("=")[0]

    def no_build(*a, **k):
        raise AssertionError("a task was built before the config was checked")

    monkeypatch.setattr(runner.launch, "make_task", no_build)
    with pytest.raises(SystemExit) as exc:
        cli.main(["task=reach2d", *GROUP_BASE[group], override, f"output_root={tmp_path}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("gpsexp: error: "), err
    assert key in err, err
    assert "Traceback" not in err and "_target_" not in err
    assert not (tmp_path / "mlflow.db").exists()
