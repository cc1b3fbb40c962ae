"""benchmarks/mutants.py on a tiny tree: a mutant the tests see is killed, one they do not see
survives, one whose text is gone is stale, the file is restored after each, and every mutant of
the project's list still matches its module exactly once."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import mutants  # noqa: E402


def test_killed_survived_and_stale_on_a_tiny_tree(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    src = "def f():\n    return 1  # the answer\n\n\ndef g():\n    return 5\n"
    (tmp_path / "pkg" / "mod.py").write_text(src)
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_mod.py").write_text("from pkg.mod import f\n\n\ndef test_f():\n    assert f() == 1\n")
    M = mutants.Mutant
    seen = M("seen", "pkg/mod.py", "return 1", "return 2", ("tests/test_mod.py",), "")
    unseen = M("unseen", "pkg/mod.py", "return 5", "return 6", ("tests/test_mod.py",), "")
    gone = M("gone", "pkg/mod.py", "return 7", "return 8", ("tests/test_mod.py",), "")
    two = M("two", "pkg/mod.py", ("return 1", "return 5"), ("return 1 + 0", "return 0"), ("tests/test_mod.py",), "")
    assert mutants.run_one(tmp_path, seen, 120, None)[0] == "killed"
    assert (tmp_path / "pkg" / "mod.py").read_text() == src  # restored
    assert mutants.run_one(tmp_path, unseen, 120, None)[0] == "survived"
    assert mutants.run_one(tmp_path, gone, 120, None)[0] == "stale"
    assert mutants.run_one(tmp_path, two, 120, None)[0] == "survived"  # both edits applied, f unchanged in value
    assert (tmp_path / "pkg" / "mod.py").read_text() == src


def test_the_project_list_is_current_and_large_enough():
    assert len(mutants.MUTANTS) >= 27 and len({m.id for m in mutants.MUTANTS}) == len(mutants.MUTANTS)
    for m in mutants.MUTANTS:
        text = (ROOT / m.path).read_text()
        for old in (m.old if isinstance(m.old, tuple) else (m.old,)):
            assert text.count(old) == 1, (m.id, old[:60])
        assert all((ROOT / t).is_file() for t in m.tests), m.id
