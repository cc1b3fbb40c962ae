"""The documentation's links and the results page (docs/results.md): every relative link and
image of README.md and docs/*.md points at a file of the repository, the committed figures are
small PNGs, and every claim in the results table carries one of the allowed verdicts."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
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


@pytest.mark.parametrize("doc", DOCS + sorted((ROOT / "docs" / "experiments").glob("*.md")),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_absolute_machine_paths(doc):
    """Files are named relative to the repository or to the outputs folder: a reader has none of
    the machine's folders."""
    hits = re.findall(r"(?<![\w.:/])/(?:work|tmp|root|home|check|Users|mnt)/[^\s`)]*", doc.read_text())
    assert not hits, f"{doc.name}: absolute paths {hits[:5]}"
