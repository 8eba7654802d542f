"""The documentation is reference, not a diary: no labels relative to when it was written,
no times of day, no commit hashes; every page it links to exists; the README stays a front
page."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").glob("*.md"))]
DIARY = [
    (re.compile(r"\b(this|last|previous|next) session\b|\bsessions? before\b", re.I), "session"),
    (re.compile(r"\bprevious README\b|\btoday\b|\byesterday\b", re.I), "relative date"),
    (re.compile(r"\b\d{2}:\d{2}\b"), "time of day"),
    (re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b"), "commit hash"),
]


def _findings(text: str) -> list[str]:
    return [f"{what}: {m.group(0)!r}" for pattern, what in DIARY for m in pattern.finditer(text)]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_diary_in_the_docs(page):
    assert _findings(page.read_text(encoding="utf-8")) == []


def test_the_diary_check_can_fail():
    found = _findings("This session (02:56, commit b8e3b05) beat the previous README.")
    assert len(found) == 4


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_lead_somewhere(page):
    text = page.read_text(encoding="utf-8")
    missing = [t for t in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
               if not t.startswith("http") and not (page.parent / t).exists()]
    assert missing == []


def test_readme_is_a_front_page():
    assert len((REPO / "README.md").read_text(encoding="utf-8").splitlines()) <= 300


def test_readme_install_works_from_a_checkout():
    """The README installs what `make wheel` builds (tests/test_wheel.py installs that wheel
    into a fresh environment), and names no wheel file as if it could be downloaded."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    install = text[text.index("## Install"):text.index("## Quick start")]
    assert "make wheel" in install and 'pip install "$(ls dist/shiftstack-*.whl)' in install
    assert re.search(r"^DIST \?= dist$", (REPO / "Makefile").read_text(), re.M)
    assert not re.search(r"shiftstack-\d[\w.]*-cp\d+", text)


def test_code_cites_the_projects_method_page():
    """The specification lives in the repository: code and tests cite docs/method.md."""
    stale = [str(p.relative_to(REPO)) for d in ("crates", "python", "tests")
             for p in (REPO / d).rglob("*") if p.suffix in (".rs", ".py")
             and p.name != "test_docs.py" and "METHOD.md" in p.read_text(encoding="utf-8")]
    assert stale == []


def _tool(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "tools" / "figures" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_measured_block_is_its_results_files_output():
    """Every `<!-- numbers: NAME -->` block of README.md and docs/ is what
    tools/figures/docs_numbers.py writes from the committed results files, number for
    number (`make figures` rewrites them)."""
    tool = _tool("docs_numbers")
    assert tool.stale() == []
    names = {name for page in tool.pages() for name, _ in tool.blocks(page.read_text(encoding="utf-8"))}
    assert names == set(tool.BLOCKS), "a block is defined but no page shows it, or the reverse"


def test_every_results_file_is_shown_and_explained():
    """Each results file feeds a block and docs/results/README.md says which command makes it."""
    tool = _tool("docs_numbers")
    used = {f for _, files in tool.BLOCKS.values() for f in files}
    files = {p.name for p in (REPO / "docs" / "results").glob("*.json")}
    assert files == used
    index = (REPO / "docs" / "results" / "README.md").read_text(encoding="utf-8")
    assert [f for f in sorted(files) if f"`{f}`" not in index] == []


def test_the_block_check_can_fail(tmp_path, monkeypatch):
    """A page whose block differs from its results file's in one number is caught."""
    tool = _tool("docs_numbers")
    page = (REPO / "docs" / "ensemble.md").read_text(encoding="utf-8")
    row = next(line for line in page.splitlines() if line.startswith("| cornell | 16 | 64 |"))
    cells = row.split(" | ")
    cells[3] = "0.9999"
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("no blocks\n", encoding="utf-8")
    (tmp_path / "docs" / "ensemble.md").write_text(page.replace(row, " | ".join(cells)), encoding="utf-8")
    monkeypatch.setattr(tool, "REPO", tmp_path)
    assert tool.stale() == ["docs/ensemble.md: ensemble-tables"]
    (tmp_path / "docs" / "ensemble.md").write_text(page, encoding="utf-8")
    assert tool.stale() == []


DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")


def _dated_lines_outside_blocks(text: str) -> list[str]:
    """Lines that carry a measurement's date but are not in a numbers block or code."""
    out, code = [], False
    for line in _tool("docs_numbers").BLOCK.sub("", text).splitlines():
        if line.startswith("```"):
            code = not code
        elif not code and DATE.search(line):
            out.append(line)
    return out


@pytest.mark.parametrize("page", [p for p in PAGES if p.name != "CHANGELOG.md"], ids=lambda p: p.name)
def test_dated_numbers_come_from_results_files(page):
    """A number measured on a day is written from a results file (a numbers block), not
    typed into the prose, where no test would see it drift."""
    assert _dated_lines_outside_blocks(page.read_text(encoding="utf-8")) == []


def test_the_date_check_can_fail():
    text = ("Typed: 0.33 s (2026-12-23).\n<!-- numbers: x -->\nHeld, 2026-12-24.\n"
            "<!-- /numbers -->\n```\nshiftstack info  # 2026-12-24\n```\n")
    assert _dated_lines_outside_blocks(text) == ["Typed: 0.33 s (2026-12-23)."]
