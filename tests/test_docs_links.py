"""Every relative link in README.md and docs/*.md leads somewhere: the file exists (relative to the page
that links it) and a ``#anchor`` names a heading of its page (GitHub's slug rule). Moving a section or a
result file otherwise breaks links silently; web links are not checked (no network in the tests)."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Dict, Iterator, List, Set, Tuple
from urllib.parse import unquote

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
"""An inline link or image, ``[text](target "title")``; group 1 is the target."""
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$")
INLINE_CODE = re.compile(r"`+[^`]*`+")
EXTERNAL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")
"""A target with a scheme (``https:``, ``mailto:``, ...)."""


def prose_lines(markdown: str) -> Iterator[Tuple[int, str]]:
    """``(line number, line)`` outside fenced code blocks, where a ``#`` or ``[x](y)`` is code, not markup."""
    in_fence = False
    for number, line in enumerate(markdown.splitlines(), start=1):
        if FENCE.match(line):
            in_fence = not in_fence
            continue
        if not in_fence:
            yield number, line


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped (letters, digits, ``_``, ``-``
    and spaces stay), each space a hyphen. Inline markup (backticks, emphasis) goes with the punctuation."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link in a heading keeps its text
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors_of(markdown: str) -> Set[str]:
    """Every heading anchor of a page, repeated headings numbered ``-1``, ``-2`` as GitHub does."""
    seen: Dict[str, int] = {}
    anchors = set()
    for _, line in prose_lines(markdown):
        match = HEADING.match(line)
        if not match:
            continue
        slug = github_slug(match.group(1))
        anchors.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
        seen[slug] = seen.get(slug, 0) + 1
    return anchors


def links_of(markdown: str) -> Iterator[Tuple[int, str]]:
    """``(line number, target)`` of each inline link or image in prose (code spans and blocks skipped)."""
    for number, line in prose_lines(markdown):
        for match in LINK.finditer(INLINE_CODE.sub("", line)):
            yield number, match.group(1)


def broken_links(page: Path) -> List[str]:
    """What is wrong with each relative link of ``page``, one line per broken link."""
    problems = []
    for number, target in links_of(page.read_text()):
        if EXTERNAL.match(target):
            continue
        path_part, _, anchor = target.partition("#")
        linked = (page.parent / unquote(path_part)).resolve() if path_part else page
        where = f"{os.path.relpath(page, REPO)}:{number}: {target}"
        if not linked.exists():
            problems.append(f"{where}: no such file {linked}")
        elif anchor and linked.suffix == ".md" and unquote(anchor) not in anchors_of(linked.read_text()):
            problems.append(f"{where}: {linked.name} has no heading with anchor #{anchor}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page):
    assert list(links_of(page.read_text())), f"{page} has no links: the pattern no longer finds them"
    assert broken_links(page) == []


def test_github_slugs():
    assert github_slug("Data that `--data` accepts") == "data-that---data-accepts"
    assert github_slug("`reliable: false`: when the front end is not sure") == (
        "reliable-false-when-the-front-end-is-not-sure"
    )
    assert github_slug("What happens when…") == "what-happens-when"
    assert github_slug("2. Train, and watch it in the viewer") == "2-train-and-watch-it-in-the-viewer"
    assert anchors_of("# Notes\n## Notes\n```\n# not a heading\n```\n") == {"notes", "notes-1"}


def test_a_broken_link_or_anchor_is_reported(tmp_path):
    (tmp_path / "there.md").write_text("# Here it is\n")
    page = tmp_path / "page.md"
    page.write_text(
        "# Top\n[ok](there.md#here-it-is) [web](https://example.org/x) [self](#top) `[code](nowhere.md)`\n"
        "[gone](missing.md) ![img](pics/none.png) [bad anchor](there.md#not-here) [bad self](#nothing)\n"
        "```\n[in a block](nowhere.md)\n```\n"
    )
    problems = broken_links(page)
    assert len(problems) == 4, problems
    assert all(":3: " in p for p in problems)
