"""The README and the documentation site's sources: short, true to their rules, complete.

The site itself is built by `make docs` (mkdocs in strict mode, which fails on a broken
link); these checks need no mkdocs.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def _pages():
    return sorted(DOCS.glob("*.md")) + [ROOT / "README.md"]


def test_readme_is_short_with_exactly_two_quickstart_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    quick = text.split("## Quickstart", 1)[1].split("## ", 1)[0]
    block = quick.split("```bash\n", 1)[1].split("```", 1)[0]
    commands = [ln for ln in block.splitlines() if ln.strip()]
    assert commands == ["make compare", "make test"]
    # .ci/run runs the second
    assert "make test\n" in (ROOT / ".ci" / "run").read_text()


def test_no_work_log_vocabulary_in_user_facing_text():
    bad = re.compile(r"\b(issue[- ]\d+|issues \d|Update \d+|this issue|the issue's)\b", re.I)
    hits = [f"{p.name}:{i + 1}: {ln.strip()}" for p in _pages()
            for i, ln in enumerate(p.read_text().splitlines()) if bad.search(ln)]
    assert not hits, hits


def test_every_page_is_in_the_site_navigation_and_every_entry_exists():
    nav = (ROOT / "mkdocs.yml").read_text().split("\nnav:", 1)[1]
    entries = re.findall(r":\s*(\S+\.(?:md|ipynb))\s*$", nav, re.M)
    for e in entries:
        if e.startswith("notebooks/"):
            assert (ROOT / e).exists(), e  # copied into the site by docs/build.py
        else:
            assert (DOCS / e).exists(), e
    listed = {e for e in entries if e.endswith(".md")}
    assert {p.name for p in DOCS.glob("*.md")} == listed


def test_every_include_names_a_generated_file():
    for p in DOCS.glob("*.md"):
        for path in re.findall(r"^<!-- include: (\S+) -->$", p.read_text(), re.M):
            assert (ROOT / path).exists(), (p.name, path)


def test_the_suites_slowest_first_order_names_real_files_and_make_keeps_it():
    """tests/conftest.py's slowest-first order names test files that exist, once each, and
    every pytest-xdist run of the Makefile keeps that order (without
    `--no-loadscope-reorder`, xdist hands out the files by their number of tests)."""
    from conftest import SLOW_FILES_FIRST

    assert len(set(SLOW_FILES_FIRST)) == len(SLOW_FILES_FIRST)
    missing = [n for n in SLOW_FILES_FIRST if not (ROOT / "tests" / n).is_file()]
    assert not missing
    make = (ROOT / "Makefile").read_text()
    assert re.search(r"^XDIST = .*--dist loadfile --no-loadscope-reorder$", make, re.M)
    # test, scripts-smoke and test-min: their parallel runs all take XDIST (the rerun of
    # a crashed worker's tests is one process, not xdist)
    assert make.count("--dist") == 1 and make.count("-m pytest $(XDIST)") == 3
