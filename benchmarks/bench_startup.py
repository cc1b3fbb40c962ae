"""Start-up time of the CLI: wall clock from process start to the first progress line.

    python benchmarks/bench_startup.py                     # this checkout, 3 runs per case
    python benchmarks/bench_startup.py --repo /tmp/before  # another checkout (e.g. `git archive`)
    python benchmarks/bench_startup.py --runs 5 --fresh-numba

Runs ``python -m gpsexp.cli task=reach2d iterations=1 seeds=1 render_every=0`` from the
checkout's directory (so its ``gpsexp`` is imported) and reads stdout line by line. Cases:
``cold store`` (a fresh output_root: schema creation + migrations), ``warm store`` (the same
output_root again). ``--fresh-numba`` adds a case with an empty NUMBA_CACHE_DIR (first-run
compile). Prints, per case, the median and min of: wall time to the header line ("gpsexp: ..."),
wall time to the first "[seed 0] iter" line, the CPU time (user + sys, from /proc) the process
had used when it printed that line, and the total wall time. With seeds=1 everything runs in the
one process, so the CPU column is the start-up cost independent of the machine's load.
Not a test; wall numbers depend on the machine's load.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ARGS = ["task=reach2d", "iterations=1", "seeds=1", "render_every=0"]


def _cpu_seconds(pid: int) -> float:
    """user + sys CPU seconds of a live process (Linux /proc)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def one_run(repo: str, output_root: str, env: dict) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "gpsexp.cli", *ARGS, f"output_root={output_root}"],
                            cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    out = {"header": float("nan"), "first_iter": float("nan"), "cpu_first_iter": float("nan")}
    for line in proc.stdout:
        now = time.perf_counter() - t0
        if line.startswith("gpsexp:") and out["header"] != out["header"]:
            out["header"] = now
        if line.startswith("[seed 0] iter") and out["first_iter"] != out["first_iter"]:
            out["first_iter"] = now
            out["cpu_first_iter"] = _cpu_seconds(proc.pid)
    err = proc.stderr.read()
    proc.wait()
    out["total"] = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"run failed (rc={proc.returncode}):\n{err[-2000:]}")
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--fresh-numba", action="store_true")
    a = ap.parse_args(argv)
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    env.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        one_run(a.repo, f"{tmp}/prime", env)  # numba cache and OS file cache warm for the cases below
        cases: dict[str, list[dict]] = {"cold store": [], "warm store": []}
        warm_root = f"{tmp}/warm"
        one_run(a.repo, warm_root, env)
        for i in range(a.runs):
            cases["cold store"].append(one_run(a.repo, f"{tmp}/cold{i}", env))
            cases["warm store"].append(one_run(a.repo, warm_root, env))
            if a.fresh_numba:
                cases.setdefault("fresh numba cache", []).append(
                    one_run(a.repo, f"{tmp}/nb{i}", {**env, "NUMBA_CACHE_DIR": f"{tmp}/numba{i}"}))
    print(f"repo {a.repo}: {' '.join(ARGS)}; {a.runs} runs per case, seconds (median / min)")
    keys = ("header", "first_iter", "cpu_first_iter", "total")
    heads = ("to header", "to first iter", "CPU to 1st iter", "total")
    print(f"{'case':<20}" + "".join(f"{h:>18}" for h in heads))
    for name, rs in cases.items():
        cells = []
        for key in keys:
            v = [r[key] for r in rs]
            cells.append(f"{statistics.median(v):7.2f} / {min(v):5.2f}")
        print(f"{name:<20}" + "".join(f"{c:>18}" for c in cells))


if __name__ == "__main__":
    main()
