"""gpsexp.provenance: the commit (with -dirty) and the library versions a launch records."""
from __future__ import annotations

import platform
import subprocess

import mujoco
import numpy as np
import pytest

from gpsexp import provenance


def _git(cwd, *args):
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def test_git_commit_clean_dirty_and_outside_a_checkout(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("one\n")
    _git(repo, "add", "a.txt")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "first")
    head = _git(repo, "rev-parse", "HEAD")
    monkeypatch.setattr(provenance, "_ROOT", repo)
    assert provenance.git_commit(short=False) == head
    assert provenance.git_commit() == head[:7]
    (repo / "untracked.txt").write_text("not part of the code\n")
    assert provenance.git_commit() == head[:7]  # untracked files do not make it dirty
    (repo / "a.txt").write_text("two\n")
    assert provenance.git_commit() == head[:7] + "-dirty"
    assert provenance.git_commit(short=False) == head + "-dirty"
    monkeypatch.setattr(provenance, "_ROOT", tmp_path / "nowhere")
    assert provenance.git_commit() == "unknown"


def test_library_versions(monkeypatch):
    v = provenance.library_versions()
    assert list(v) == ["python", *provenance.LIBRARIES]
    assert v["python"] == platform.python_version()
    assert v["mujoco"] == mujoco.__version__ and v["numpy"] == np.__version__
    monkeypatch.setattr(provenance, "LIBRARIES", ("numpy", "no-such-distribution-gpsexp"))
    assert provenance.library_versions() == {"python": platform.python_version(), "numpy": np.__version__,
                                             "no-such-distribution-gpsexp": "not installed"}


@pytest.mark.parametrize("short", [True, False])
def test_git_commit_of_this_checkout(short):
    root = provenance._ROOT
    try:
        head = _git(root, "rev-parse", *(["--short=7"] if short else []), "HEAD")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("the package is not in a git checkout")
    dirty = bool(_git(root, "status", "--porcelain", "--untracked-files=no"))
    assert provenance.git_commit(short) == head + ("-dirty" if dirty else "")
