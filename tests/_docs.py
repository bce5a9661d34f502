"""The documentation as tests read it: README.md and docs/*.md, their fenced blocks and links."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"

# A fence with its language, optionally right below an HTML comment marker (<!-- runnable -->).
BLOCK = re.compile(r"(?:<!--\s*(?P<marker>[^>\n]+?)\s*-->\s*\n)?^```(?P<lang>\w*)\n(?P<code>.*?)^```",
                   re.M | re.S)
FENCE = re.compile(r"^```.*?^```", re.M | re.S)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


@dataclass(frozen=True)
class Block:
    """One fenced block of a page: where it is, its language, its marker and its code."""

    page: Path
    line: int
    lang: str
    marker: str
    code: str

    @property
    def name(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def pages() -> list[Path]:
    """README.md and every docs page; OFFBENCH_README swaps in a draft README to check it."""
    readme = Path(os.environ.get("OFFBENCH_README") or README)
    return [readme, *sorted(DOCS.rglob("*.md"))]


def docs_text() -> str:
    """Every page, one after the other (for a test that a listing is shown somewhere)."""
    return "\n".join(p.read_text("utf-8") for p in pages())


def blocks(page: Path) -> list[Block]:
    text = page.read_text("utf-8")
    return [Block(page, text.count("\n", 0, m.start("code")), m["lang"], m["marker"] or "",
                  m["code"]) for m in BLOCK.finditer(text)]


def links(page: Path) -> list[str]:
    """The page's link and image targets outside code blocks and inline code."""
    prose = re.sub(r"`[^`\n]*`", "", FENCE.sub("", page.read_text("utf-8")))
    return LINK.findall(prose)
