"""One colour per algorithm, the same on every page, plot and PNG of every board.

A colour picked by an algorithm's position in a figure changes when a board lacks one
algorithm or gains a plug-in; a reader comparing two boards then reads one method's
curve as another's. So the built-ins own fixed colours, and any other name gets one
from a hash of the name (stable across processes, unlike Python's ``hash``).
"""

from __future__ import annotations

import hashlib

# The built-ins' colours: the palette's first five, in the paper's order (the colours the
# committed curves drew them in when every built-in was on a board), and BCQ's, one that
# no other name is given (so no plug-in's colour moved when it joined).
BUILTIN_COLORS = {"dql": "#1f77b4", "cql": "#d62728", "iql": "#2ca02c", "diql": "#ff7f0e",
                  "bc": "#9467bd", "bcq": "#000000"}
# For every other name: distinct from the built-ins' and from each other.
OTHER_COLORS = ("#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#393b79",
                "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#e6550d")


def algo_color(name: str) -> str:
    """The hex colour of algorithm ``name`` in every table legend, plot and PNG."""
    if name in BUILTIN_COLORS:
        return BUILTIN_COLORS[name]
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return OTHER_COLORS[int.from_bytes(digest[:4], "big") % len(OTHER_COLORS)]
