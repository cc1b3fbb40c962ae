"""The documentation's links and the results page (docs/results.md): every relative link and
image of README.md and docs/*.md points at a file of the repository, the committed figures are
small PNGs, and every claim in the results table carries one of the allowed verdicts."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "experiments").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
VERDICTS = ("holds", "partly", "does not hold", "not measured at those budgets")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc):
    missing = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"[a-z]+://|#|mailto:", target):
            continue
        path = (doc.parent / target.split("#")[0]).resolve()
        if not path.exists():
            missing.append(target)
    assert not missing, f"{doc.name}: links to missing files {missing}"


def test_results_page_is_linked_and_its_figures_are_small_pngs():
    assert "docs/results.md" in (ROOT / "README.md").read_text()
    page = (ROOT / "docs" / "results.md").read_text()
    images = [t for t in LINK.findall(page) if t.endswith(".png")]
    assert len(images) >= 2  # Figures 1 and 2
    for target in images:
        data = (ROOT / "docs" / target).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", target
        assert len(data) < 400_000, f"{target}: {len(data)} bytes (keep committed figures small)"


def test_every_claim_has_a_verdict():
    page = (ROOT / "docs" / "results.md").read_text()
    rows = [line for line in page.splitlines() if re.match(r"\|\s*\d+\s*\|", line)]
    assert len(rows) >= 10
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 4, row
        verdict = re.sub(r"\*\*([^*]+)\*\*.*", r"\1", cells[2]).strip()
        assert verdict in VERDICTS, f"claim {cells[0]}: verdict {cells[2]!r} not one of {VERDICTS}"
        assert cells[3], f"claim {cells[0]}: no measurement"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_absolute_machine_paths(doc):
    """Files are named relative to the repository or to the outputs folder: a reader has none of
    the machine's folders."""
    hits = re.findall(r"(?<![\w.:/])/(?:work|tmp|root|home|check|Users|mnt)/[^\s`)]*", doc.read_text())
    assert not hits, f"{doc.name}: absolute paths {hits[:5]}"


# -- the README as the front door --------------------------------------------------------------
README = (ROOT / "README.md").read_text()


def test_readme_is_short():
    assert len(README.splitlines()) <= 250


@pytest.mark.parametrize("group", ["task", "algo", "prior", "preset"])
def test_every_config_option_is_in_the_readme_tables(group):
    """Each option of a config group (its YAML files and its schema entries) appears, in
    backticks, in a table row of the README."""
    from gpsexp.config import group_options

    rows = "\n".join(line for line in README.splitlines() if line.startswith("|"))
    named = set(re.findall(r"`([a-z0-9_]+)`", rows))
    options = group_options(group)
    assert options and not set(options) - named, f"{group} options missing from the README's tables: {sorted(set(options) - named)}"


def test_configuration_page_is_generated_from_the_schema():
    """docs/configuration.md is exactly what the schema generates (python -m gpsexp.schema.docs):
    every key of every group with its type, default and meaning."""
    from gpsexp.schema import ALGOS, PRIORS, Config, PolicyConfig, TaskConfig, rows
    from gpsexp.schema.docs import markdown

    page = (ROOT / "docs" / "configuration.md").read_text()
    assert page == markdown(), "docs/configuration.md is stale: python -m gpsexp.schema.docs > docs/configuration.md"
    keys = [k for s in (Config, TaskConfig, PolicyConfig, *ALGOS.values(), *PRIORS.values()) for k, *_ in rows(s)]
    assert len(keys) > 150
    for key in keys:
        leaf = key.rsplit(".", 1)[-1]
        assert f".{leaf}`" in page or f"`{leaf}`" in page, key
    assert not re.search(r"\| `[\w.]*_target_` \|", page)  # no internals among the keys


def test_no_first_person_singular():
    for doc in DOCS:
        text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)
        hits = re.findall(r"(?:^|[.;:,] |\n)I (?:[a-z]+)|\bI (?:did|found|read|measured|think|ran|chose|made)\b", text)
        assert not hits, f"{doc.name}: {hits[:3]}"


def _what_you_see():
    block = README.split("## The first run, and what you see", 1)[1].split("```", 2)[1]
    return [line for line in block.splitlines() if line.strip()]


def test_what_you_see_matches_what_the_program_prints():
    """The README's console block, re-printed by the functions that print it today: the header's
    fields, each progress line (``progress_line`` from the numbers it shows) and the summary table
    (``summary_lines`` from the seeds' final and best values)."""
    from gpsexp.runner import SeedResult, progress_line, summary_lines

    lines = _what_you_see()
    # the start steps that took more than a second (gpsexp.console.slow_step), as the runner words them
    steps = re.compile(r"(opening the MLflow store \S+|building the task and the algorithm|starting \d+ seed workers"
                       r"|\[seed \d+\] (importing torch|building the task and the algorithm|loading the compiled kernels)) \.\.\.")
    start = [line for line in lines if line.endswith(" ...")]
    assert all(steps.fullmatch(line) for line in start), start
    from gpsexp.runner import launch, seed
    import inspect

    src = inspect.getsource(launch) + inspect.getsource(seed)
    for word in ("opening the MLflow store", "starting {n_jobs} seed workers", "importing torch",
                 "building the task and the algorithm", "loading the compiled kernels"):
        assert word in src, word  # the wording the README shows is the runner's
    lines = [line for line in lines if not line.endswith(" ...")]
    assert re.fullmatch(r"gpsexp: \w+ / \w+ / prior=\w+  samples=\d+  seeds=\[[\d, ]+\]  iterations=\d+  workers=\d+", lines[0])
    assert re.fullmatch(r"MLflow: \S+  experiment=\w+  parent run=[0-9a-f]{32}", lines[1])
    prog = re.compile(r"\[seed (\d+)\] iter +(\d+)/(\d+)  samples +(\d+)  (\w+) ([\d.]+)  eval ([\d.]+)  eta ([\d.e-]+)  ([\d.]+)s")
    n_prog = 0
    for line in lines:
        m = prog.fullmatch(line)
        if line.startswith("[seed"):
            assert m, line
            seed, it, its, samples, metric, val, ev, eta, sec = m.groups()
            row = {"samples": int(samples), metric: float(val), f"eval_{metric}": float(ev), "diag/eta": float(eta),
                   "time/iteration_s": float(sec)}
            assert progress_line(f"seed {seed}", int(it), int(its), row, metric) == line
            n_prog += 1
    assert n_prog >= 3
    i = next(j for j, line in enumerate(lines) if line.lstrip().startswith("seed  status"))
    table = lines[i:i + 4]
    metric = table[0].split("final ")[1].split()[0]
    results = []
    for line in table[1:]:
        seed, status, run_id, final, best, samples = line.split()
        rows = [{"samples": int(samples), metric: float(best)}, {"samples": int(samples), metric: float(final)}]
        results.append(SeedResult(int(seed), run_id, status, rows))
    assert summary_lines(results, metric, "min") == table
    assert lines[-1].startswith("parent run ") and "browse with: mlflow ui --backend-store-uri" in lines[-1]
