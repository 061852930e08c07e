"""The user-facing pages: every relative link resolves, and they describe the project, not its history.

Checks README.md, CHANGELOG.md and docs/*.md. A link is ``[text](target)``; a target with a
scheme (``https:``, ``mailto:``) is not followed. A ``#anchor`` must name a heading of the target
page, slugged the way GitHub renders headings (lower case, punctuation dropped, spaces to hyphens).
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~)")


def _prose(text):
    """The page without its fenced code blocks (a link-like string in code is not a link)."""
    out, in_code = [], False
    for line in text.splitlines():
        if FENCE.match(line.strip()):
            in_code = not in_code
            continue
        if not in_code:
            out.append(line)
    return "\n".join(out)


def github_slug(heading):
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)  # keeps letters (any script), digits, _, - and spaces
    return s.replace(" ", "-")


def anchors(page):
    seen, out = {}, set()
    for line in _prose(page.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = github_slug(m.group(1))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_slug_rule():
    # GitHub's rendering of headings this repository uses (checked by hand on rendered pages)
    assert github_slug("Results over seeds 1-50") == "results-over-seeds-1-50"
    assert github_slug("Exit status of `nfodd run`") == "exit-status-of-nfodd-run"
    assert github_slug("Building on a ROS 2 Jazzy install") == "building-on-a-ros-2-jazzy-install"


def _links():
    for page in PAGES:
        for m in LINK.finditer(_prose(page.read_text(encoding="utf-8"))):
            target = m.group(1) or m.group(2)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):
                continue
            yield pytest.param(page, target, id=f"{page.relative_to(ROOT)}->{target}")


@pytest.mark.parametrize("page, target", list(_links()))
def test_relative_link_resolves(page, target):
    path, _, anchor = target.partition("#")
    dest = (page.parent / path).resolve() if path else page
    assert dest.exists(), f"{page.relative_to(ROOT)}: link to {target}: no such file"
    if anchor:
        assert dest.suffix == ".md", f"{target}: anchor into a non-Markdown file"
        assert anchor in anchors(dest), (
            f"{page.relative_to(ROOT)}: link to {target}: no heading with that anchor in "
            f"{dest.relative_to(ROOT)}")


def test_pages_have_links():
    # the parametrised test above must have something to check
    assert len(list(_links())) >= 20


#: Development-history phrases that belong in CHANGELOG.md or commit messages, not in a page
#: that describes what the project does now.
HISTORY = re.compile(r"this stop|merged main|\bcommit [0-9a-f]{7,40}\b|\bissue[- ]\d+", re.IGNORECASE)


@pytest.mark.parametrize("page", [p for p in PAGES if p.name != "CHANGELOG.md"],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_history_talk(page):
    hits = [f"{page.relative_to(ROOT)}:{i}: {line.strip()[:100]}"
            for i, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
            if HISTORY.search(line)]
    assert not hits, "\n".join(hits)


def test_readme_is_a_guide():
    # a guide a newcomer reads in one sitting; depth lives in docs/
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 220, f"README.md has {len(lines)} lines"
