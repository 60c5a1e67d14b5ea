"""The README quotes the generated tables as the commands wrote them, not as they once were."""

import pytest

from helpers import ROOT

README = ROOT / "README.md"

GENERATED = {
    "docs/performance/bench.md": "python benchmarks/bench.py --output docs/performance",
    "docs/calibration/calibration.md": "drone-rad calibration --output docs/calibration",
    "docs/performance/profile.md": "python benchmarks/profile_belief.py --output docs/performance",
}


def _tables(text: str) -> list[str]:
    """The Markdown tables of ``text``, each as its lines joined."""
    tables, rows = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            rows.append(line)
        elif rows:
            tables.append("\n".join(rows))
            rows = []
    return tables


@pytest.mark.parametrize("path", GENERATED)
def test_the_readme_quotes_a_generated_table_verbatim(path):
    table = (ROOT / path).read_text().strip()
    if table not in README.read_text():
        pytest.fail(f"README.md does not quote {path} as it is; run `{GENERATED[path]}` and copy the table", pytrace=False)


def test_every_results_table_in_the_readme_is_one_of_the_suites():
    """The README's tier tables (those with the suite's columns) are ``docs/results/summary.md``'s."""
    suite = set(_tables((ROOT / "docs/results/summary.md").read_text()))
    quoted = [table for table in _tables(README.read_text()) if table.startswith("| policy | success [95 % CI]")]
    assert len(quoted) >= 4
    stale = [table.splitlines()[2] for table in quoted if table not in suite]
    assert not stale, f"README tables not in docs/results/summary.md (run `drone-rad compare --output docs/results`): {stale}"
