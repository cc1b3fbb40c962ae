"""Nothing left behind: a SIGKILLed launcher takes its workers with it, one launch at a time holds a
parent run, checkpoints are written atomically and thinned (``checkpoint_keep_every``), a run
killed anywhere resumes bit-identical (the chaos check at 3 kill points; 10 in
benchmarks/chaos.py), and an unwritable store says so in one line."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gpsexp.runner import holder
from tests import chaos
from tests.chaos import group_alive as _group_alive
from tests.test_pipeline import SMOKE, _env, _runs, _wait_for_steps


def _launch(tmp_path, *extra):
    args = [sys.executable, "-m", "gpsexp.cli", *SMOKE, f"output_root={tmp_path}", "render_every=0", *extra]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), start_new_session=True)
    return args, proc


@pytest.mark.parametrize("n_jobs", [2], ids=["parallel"])
def test_a_sigkilled_launcher_leaves_no_process_of_its_launch(tmp_path, n_jobs):
    """SIGKILL to the launching process only (the OOM killer's way): its seed workers and the log
    manager notice the parent is gone and exit; within 10 s no process of the group is left."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    _, proc = _launch(tmp_path, "seeds=2", f"n_jobs={n_jobs}", "iterations=300")
    try:
        _wait_for_steps(uri, 1, proc, tmp_path / "mlartifacts")
        before = _group_alive(proc.pid)
        assert len(before) >= 2 if n_jobs == 2 else len(before) >= 1, before  # workers and the manager are up
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        t0, left = time.time(), _group_alive(proc.pid)
        while left and time.time() - t0 < 10.0:
            time.sleep(0.25)
            left = _group_alive(proc.pid)
        assert not left, f"still running {time.time() - t0:.1f} s after the launcher died: {left}"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_a_second_launch_on_a_held_parent_is_refused_and_a_dead_holder_does_not_block(tmp_path):
    """While launch A lives (here stopped with SIGSTOP, alive but silent) ``resume=true`` of the
    same launch is refused in one line naming A's pid and host, before any work; once A is dead
    (SIGKILL) the same command resumes and finishes."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args, a = _launch(tmp_path, "seeds=1", "iterations=30")
    try:
        _wait_for_steps(uri, 1, a, tmp_path / "mlartifacts")
        os.killpg(a.pid, signal.SIGSTOP)
        b = subprocess.run(args + ["resume=true"], capture_output=True, text=True, env=_env(), timeout=300)
        assert b.returncode == 2, b.stderr[-2000:]
        lines = [ln for ln in (b.stdout + b.stderr).splitlines() if "held by another launch" in ln]
        assert len(lines) == 1 and f"pid {a.pid} on host {socket.gethostname()}" in lines[0], b.stderr[-2000:]
        assert "Traceback" not in b.stdout + b.stderr and "[seed 0] iter" not in b.stdout
    finally:
        os.killpg(a.pid, signal.SIGKILL)
        os.killpg(a.pid, signal.SIGCONT)
        a.wait()
    c, parents, children = _runs(uri)
    assert parents[0].data.tags[holder.HOLDER_TAG].split(":")[1] == str(a.pid)  # A died holding it
    p = subprocess.run(args + ["resume=true"], capture_output=True, text=True, env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "resumed at iteration" in p.stdout
    c, parents, children = _runs(uri)
    assert parents[0].info.status == "FINISHED" and children[0].info.status == "FINISHED"
    assert parents[0].data.tags[holder.HOLDER_TAG] == ""  # released at the end
    assert len(c.get_metric_history(children[0].info.run_id, "samples")) == 30


def test_holder_alive_by_pid_and_start_time_here_and_by_heartbeat_elsewhere():
    me = holder.me()
    host, pid, start = me.rsplit(":", 2)
    assert host == socket.gethostname() and pid == str(os.getpid()) and start.isdigit()
    assert holder.alive(me, None)
    assert not holder.alive(f"{host}:{pid}:{int(start) + 1}", None)  # a reused pid: another process
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    assert not holder.alive(f"{host}:{int(dead.stdout)}:{start}", None)
    now = 1_000_000.0
    assert holder.alive("elsewhere:12:34", str(now - 10), now=now)
    assert not holder.alive("elsewhere:12:34", str(now - holder.STALE_S - 1), now=now)
    assert not holder.alive("elsewhere:12:34", None, now=now)
    assert not holder.alive("garbage", None) and not holder.alive("", None)


def test_checkpoints_are_thinned_resume_and_eval_work_from_the_kept_ones(tmp_path):
    """checkpoint_keep_every=5, 12 iterations, the launch SIGKILLed in iteration 8's policy step:
    iterations 5 and 7 (the latest) are kept; resumed, the run ends with 5, 10 and 12. gpsexp-eval
    evaluates iteration 5 and the latest, and refuses iteration 7 in one line listing the kept ones."""
    from gpsexp import faults
    from tests.test_pipeline import _artifacts

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = [sys.executable, "-m", "gpsexp.cli", *SMOKE, f"output_root={tmp_path}", "render_every=0", "seeds=1",
            "algo=gps", "+preset=gps_dual", "checkpoint_keep_every=5", "iterations=12"]
    p = subprocess.run(args, capture_output=True, text=True, env=_env(**{faults.ENV: "policy_step:8"}), timeout=600)
    assert p.returncode in (-signal.SIGKILL, 128 + signal.SIGKILL), p.stderr[-3000:]
    c, _, (child,) = _runs(uri)
    ckpts = lambda: sorted(a for a in _artifacts(c, child.info.run_id, "checkpoints") if "iter_" in a)  # noqa: E731
    assert ckpts() == ["checkpoints/iter_0005.ckpt", "checkpoints/iter_0007.ckpt"]
    p = subprocess.run(args + ["resume=true"], capture_output=True, text=True, env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "resumed at iteration 8" in p.stdout + p.stderr, p.stdout
    assert ckpts() == ["checkpoints/iter_0005.ckpt", "checkpoints/iter_0010.ckpt", "checkpoints/iter_0012.ckpt"]
    assert len(c.get_metric_history(child.info.run_id, "samples")) == 12
    ev = [sys.executable, "-m", "gpsexp.evaluate", f"run={child.info.run_id}", f"tracking_uri={uri}", "rollouts=2",
          "video=false"]
    for it in ("iteration=5", "iteration=null"):
        e = subprocess.run(ev + [it], capture_output=True, text=True, env=_env(), timeout=600)
        assert e.returncode == 0, (it, e.stderr[-3000:])
        first = e.stdout.splitlines()[0]
        assert (f"iteration {it[10:] if it != 'iteration=null' else 12} of 12" in first
                and ("the kept checkpoint asked for" in first) == (it == "iteration=5")), first
    e = subprocess.run(ev + ["iteration=7"], capture_output=True, text=True, env=_env(), timeout=600)
    assert e.returncode == 2 and "Traceback" not in e.stderr, e.stderr[-2000:]
    (line,) = [ln for ln in e.stderr.splitlines() if "iteration=7" in ln]
    assert "5, 10, 12" in line, line


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    return chaos.reference(tmp_path_factory.mktemp("reference"))


@pytest.mark.parametrize("kill_at", ["policy_step:3", "artifact_write:3", "metrics_write:2"])
def test_a_run_killed_at_a_kill_point_resumes_bit_identical(tmp_path, uninterrupted, kill_at):
    """SIGKILL inside the policy step, halfway through an artifact's write (a torn file), or
    before an MLflow metrics batch; ``resume=true`` then ends bit-identical to the uninterrupted
    run: every metric of every step and the final checkpoint's policy and controllers."""
    rc, *got = chaos.kill_and_resume(tmp_path, kill_at)
    assert rc == -signal.SIGKILL or rc == 128 + signal.SIGKILL, rc  # it was killed there
    assert chaos.same(uninterrupted, tuple(got)) == []
    assert not list(tmp_path.rglob("*.partial-*")), list(tmp_path.rglob("*.partial-*"))  # no torn file left


def test_an_unwritable_store_directory_is_named_in_one_line_at_once():
    """tracking_uri in an existing directory the user cannot write: one line naming it, before any
    work (as root the check runs in a child that drops to nobody)."""
    import shutil
    import tempfile

    top = Path(tempfile.mkdtemp(prefix="gpsexp-ro-"))  # in the system temp dir: traversable by nobody
    top.chmod(0o755)
    ro = top / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for uri in (f"sqlite:///{ro}/mlflow.db", str(ro / "store"), f"file://{ro}/store"):
            _check_unwritable(ro, uri)
    finally:
        shutil.rmtree(top, ignore_errors=True)


def _check_unwritable(ro: Path, uri: str) -> None:
    code = ("import os\n"
            "from gpsexp import tracking\n"
            "if os.geteuid() == 0:\n"
            "    os.setgid(65534); os.setuid(65534)\n"
            "try:\n"
            f"    tracking.check_reachable({uri!r})\n"
            "except tracking.TrackingError as exc:\n"
            "    print(exc)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=120)
    (msg,) = p.stdout.strip().splitlines()
    assert msg == f"tracking URI {uri}: {ro} is not writable", p.stdout + p.stderr
    assert "WAL" not in msg
