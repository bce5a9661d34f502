"""The one exception type for mistakes a user can make (bad ids, bad files, bad flags).

The CLI turns an ``OffbenchError`` into one red line and a non-zero exit; anything
else is a bug and keeps its traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class OffbenchError(Exception):
    """A problem the user can fix; the message names the problem and the fix."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """Return ' Did you mean X?' for the closest choice, or '' if none is close."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return f" Did you mean '{close[0]}'?" if close else ""
