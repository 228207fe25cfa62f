"""MkDocs hook: the book's pages for BENCHMARKS.md and ARCHITECTURE.md include those files.

A page that holds the line `<!-- repo-file: BENCHMARKS.md -->` gets the file (from the
repository root) in its place. The files are written for GitHub, where a link is relative to
the repository root; each link to another repository file that the book has as a page is
rewritten to that page (`ARCHITECTURE.md#x` → `architecture.md#x`, `docs/results/a.png` →
`results/a.png`). Any other relative link stays as it is, so `mkdocs build --strict` reports
it instead of publishing a broken link.

GitHub's Markdown also lets a list start right after a paragraph line and nests lists under
a 2- or 3-space indent, where Python-Markdown needs a blank line and 4 spaces. `_lists` adds
the blank line and moves list content indented by 2 or 3 spaces (a fenced block as a whole)
to 4, so those lists render as they do on GitHub; nothing else in the text changes.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MARKER = re.compile(r"^<!-- repo-file: (?P<path>[\w./-]+) -->$", re.MULTILINE)
PAGES = {"BENCHMARKS.md": "benchmarks.md", "ARCHITECTURE.md": "architecture.md"}
ITEM = re.compile(r"^(?P<indent> *)(?:[-*+]|\d+\.) ")
FENCE = re.compile(r"^(?P<indent> *)(```|~~~)")
LINK = re.compile(r"\]\((?P<target>[^)#\s]*)(?P<anchor>#[^)\s]*)?\)")


def _rewrite(match: re.Match) -> str:
    target, anchor = match["target"], match["anchor"] or ""
    if target in PAGES:
        target = PAGES[target]
    elif target.startswith("docs/"):
        target = target[len("docs/") :]
    return f"]({target}{anchor})"


def _lists(text: str) -> str:
    out: list[str] = []
    in_list = False
    fence_shift = None  # inside a fenced block: the spaces added to each of its lines
    for line in text.split("\n"):
        if fence_shift is not None:
            out.append(" " * fence_shift + line if line.strip() else line)
            if FENCE.match(line):
                fence_shift = None
            continue
        indent = len(line) - len(line.lstrip(" "))
        item = ITEM.match(line)
        if item and indent == 0:
            if (
                out
                and out[-1].strip()
                and not in_list
                and not out[-1].startswith(("|", "#"))
            ):
                out.append("")  # Python-Markdown starts a list only after a blank line
            in_list = True
        elif line.strip() and indent == 0 and (not out or not out[-1].strip()):
            in_list = False  # a paragraph after the list
        elif line.startswith("#"):
            in_list = False
        shift = 4 - indent if in_list and 2 <= indent <= 3 else 0
        if FENCE.match(line):
            fence_shift = shift
        out.append(" " * shift + line)
    return "\n".join(out)


def _include(match: re.Match) -> str:
    text = (REPO / match["path"]).read_text(encoding="utf-8")
    return _lists(LINK.sub(_rewrite, text))


def on_page_markdown(markdown, page, config, files):
    return MARKER.sub(_include, markdown)
