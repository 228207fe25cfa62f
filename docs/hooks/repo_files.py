"""MkDocs hook: the book's pages for BENCHMARKS.md and ARCHITECTURE.md include those files.

A page that holds the line `<!-- repo-file: BENCHMARKS.md -->` gets the file (from the
repository root) in its place. The files are written for GitHub, where a link is relative to
the repository root; each link to another repository file that the book has as a page is
rewritten to that page (`ARCHITECTURE.md#x` → `architecture.md#x`, `docs/results/a.png` →
`results/a.png`). Any other relative link stays as it is, so `mkdocs build --strict` reports
it instead of publishing a broken link.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MARKER = re.compile(r"^<!-- repo-file: (?P<path>[\w./-]+) -->$", re.MULTILINE)
PAGES = {"BENCHMARKS.md": "benchmarks.md", "ARCHITECTURE.md": "architecture.md"}
LINK = re.compile(r"\]\((?P<target>[^)#\s]*)(?P<anchor>#[^)\s]*)?\)")


def _rewrite(match: re.Match) -> str:
    target, anchor = match["target"], match["anchor"] or ""
    if target in PAGES:
        target = PAGES[target]
    elif target.startswith("docs/"):
        target = target[len("docs/") :]
    return f"]({target}{anchor})"


def _include(match: re.Match) -> str:
    text = (REPO / match["path"]).read_text(encoding="utf-8")
    return LINK.sub(_rewrite, text)


def on_page_markdown(markdown, page, config, files):
    return MARKER.sub(_include, markdown)
