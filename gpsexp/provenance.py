"""Provenance of a result: the commit of the code that computed it and the library versions.

The same commit can give different numbers under different libraries: iLQG with the true model
on the swimmer went from 2.96 m to 2.29 m between two machines at one commit (d560a20), a new
MuJoCo / numpy install being the only change, while the sampling-based methods agreed to three
digits. So every launch records both (``gpsexp.runner`` tags ``git_commit`` and
``env.<library>`` on the parent and seed runs; ``gpsexp-demo`` writes the commit into the
demonstration file).
"""
from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["LIBRARIES", "git_commit", "library_versions"]

# distributions whose version can change a number: the simulator, the numerics, the network, the store
LIBRARIES = ("mujoco", "dm-control", "numpy", "scipy", "numba", "torch", "mlflow", "hydra-core")
_ROOT = Path(__file__).resolve().parents[1]


def git_commit(short: bool = True) -> str:
    """The checkout's HEAD (7 hex digits if ``short``, else 40), with ``-dirty`` appended when
    tracked files differ from it; "unknown" outside a git checkout (an installed wheel)."""
    try:
        rev = subprocess.run(["git", "rev-parse", *(["--short=7"] if short else []), "HEAD"], cwd=_ROOT,
                             capture_output=True, text=True, timeout=10)
        if rev.returncode != 0 or not rev.stdout.strip():
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=_ROOT,
                               capture_output=True, text=True, timeout=10)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def library_versions() -> dict[str, str]:
    """{"python": "3.11.7", "mujoco": "4.1.0", ...} for ``LIBRARIES`` ("not installed" if absent)."""
    out = {"python": platform.python_version()}
    for dist in LIBRARIES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
