"""The gpsexp package of another git revision, for before/after benchmarks.

``package_at(rev, tmp)``: extracts ``gpsexp/`` of revision ``rev`` into the directory ``tmp`` and
returns ``tmp``, to put first on a child process's PYTHONPATH (``child_env``). The benchmark
scripts themselves stay those of the worktree, so both sides run the same measurement.
"""
from __future__ import annotations

import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def package_at(rev: str, tmp: str) -> str:
    arch = subprocess.run(["git", "-C", ROOT, "archive", rev, "gpsexp"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", tmp], input=arch, check=True)
    return tmp


def child_env(path: str) -> dict:
    """The environment of a child process that imports gpsexp from ``path`` (PYTHONPATH, and
    GPSEXP_FROM for scripts that put a package path first on sys.path themselves)."""
    return dict(os.environ, PYTHONPATH=path, GPSEXP_FROM=path)
