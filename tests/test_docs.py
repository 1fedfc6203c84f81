"""The docs stay true: the README is a page for users, every link in it and in docs/
leads somewhere, its results table is what the paper suite measured, and the product
cites nothing it does not contain."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
GAITS = {"adaptive": ("adaptive", 0.05, "auto"), "adaptive, offset off": ("adaptive", 0.05, "off"),
         "regular": ("regular", 0.02, "off"), "regular, 5 cm lift": ("regular", 0.05, "off"),
         "tripod": ("tripod", 0.02, "off")}


def test_the_readme_is_a_page_for_users():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    for command in ("make demo", "make test", "make check"):
        assert command in text


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_leads_to_a_file(page):
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
    missing = [t for t in links if "://" not in t and not (page.parent / t).exists()]
    assert not missing, f"{page.name} links to files that are not there: {missing}"


def paper_results() -> dict[tuple[str, str], dict]:
    runs = json.loads((ROOT / "docs" / "results" / "results.json").read_text())["results"]
    by = {}
    for label, (gait, lift, offset) in GAITS.items():
        for r in runs:
            if (r["gait"], r["step_height_m"], r["body_offset"]) == (gait, lift, offset):
                by[(r["terrain"], label)] = r
    return by


def test_the_readme_results_are_the_paper_suites():
    text = README.read_text()
    head = re.search(r"^\| terrain \| (.+) \|$", text, re.M)
    assert head is not None
    labels = [c.strip() for c in head.group(1).split("|")]
    assert labels == list(GAITS)
    results = paper_results()
    rows = re.findall(r"^\| `([a-z0-9:]+)`(, \d fields)? \| (.+) \|$", text, re.M)
    assert len(rows) == 5
    for terrain, fields, cells in rows:
        for label, cell in zip(labels, (c.strip() for c in cells.split("|")), strict=True):
            if fields:  # blocks:4, fields 1..n: how many it walked
                n = int(fields.strip(", fields"))
                walked = sum(results[(f"{terrain}:{k}", label)]["success"] for k in range(1, n + 1))
                assert cell == f"walks {walked} of {n}", (terrain, label, cell)
                continue
            r = results[(terrain, label)]
            if r["success"]:
                m = re.fullmatch(r"walks, (\d+) s", cell)
                assert m and abs(int(m.group(1)) - r["sim_time_s"]) <= 1, (terrain, label, cell, r["sim_time_s"])
            else:
                assert cell == f"stuck at {r['distance_m']:.2f} m", (terrain, label, cell, r["distance_m"])


def test_nothing_cites_what_the_repository_does_not_hold():
    """No pointer to the team's own notes, and no tracker numbers in code: users have
    neither."""
    files = [p for p in ROOT.rglob("*") if p.is_file() and p.suffix in (".py", ".toml", ".md", ".json5", ".service")
             and ".venv" not in p.parts and "out" not in p.parts and not p.name.startswith(".")]
    for p in files:
        text = p.read_text(errors="replace")
        assert not re.search(r"\bDESIGN\.md\b|\bSTYLE\.md\b|\.\./shared/", text), f"{p.relative_to(ROOT)} cites notes users lack"
        if p.suffix == ".py":
            assert not re.search(r"(#|\"\"\").*\bissues? #?\d+", text), f"{p.relative_to(ROOT)} names a tracker issue"


def test_the_results_page_copies_the_suites_own_tables():
    """docs/results.md quotes the paper suite's table and the sweep's slope boundaries; each
    quoted row is in the table the suite wrote, so a re-run suite cannot leave it stale."""
    page = (ROOT / "docs" / "results.md").read_text()
    paper = (ROOT / "docs" / "results" / "table.md").read_text().splitlines()
    sweep = (ROOT / "docs" / "results" / "sweep" / "table.md").read_text().splitlines()
    quoted_paper = [ln for ln in page.splitlines() if ln.startswith("| `") and ln.count(" | ") == 10]
    quoted_sweep = [ln for ln in page.splitlines() if re.match(r"^\| 0\.\d \| \d", ln)]
    assert len(quoted_paper) == 15 and len(quoted_sweep) == 4
    for row in quoted_paper:
        assert row in paper, f"not in docs/results/table.md: {row}"
    for row in quoted_sweep:
        assert row in sweep, f"not in docs/results/sweep/table.md: {row}"
