"""The exceptions for problems a user can fix (bad ids, damaged files, bad options).

The CLI turns an ``OffbenchError`` into one red line and exit code 2; anything else is
a bug and keeps its traceback. Subclasses let library callers tell the cases apart;
every message still names the problem and the fix.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class OffbenchError(Exception):
    """A problem the user can fix; the message names the problem and the fix."""


class UnknownIdError(OffbenchError, LookupError):
    """A dataset, algorithm or environment id that is not registered or installed."""


class InvalidInputError(OffbenchError, ValueError):
    """A malformed id, option value, path or size (refused before any work starts)."""


class DamagedDataError(OffbenchError):
    """A dataset, manifest, mirror index, checkpoint or run file that is damaged or hostile."""


class DivergedError(OffbenchError):
    """Training produced a non-finite loss or metric."""


class AgentOutputError(OffbenchError):
    """An agent (a plug-in, mostly) returned what the Agent protocol rules out, e.g. an
    action outside the environment's action space."""


class BadProtocolError(OffbenchError):
    """A run protocol that cannot be honoured (options differ from a run being resumed, ...)."""


class NotInstalledError(OffbenchError, LookupError):
    """A dataset id the local store does not hold; the message says how to get it.

    Not an ``UnknownIdError``: a standard id is known, just not downloaded yet.
    """


class BusyError(OffbenchError):
    """A folder is in use by another live offbench process."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """Return ' Did you mean X?' for the closest choice, or '' if none is close.

    Case is ignored in the match (``DIQL`` finds ``diql``), never in the answer.
    """
    folded = {c.casefold(): c for c in choices if c != name}
    close = difflib.get_close_matches(name.casefold(), list(folded), n=1, cutoff=0.5)
    return f" Did you mean '{folded[close[0]]}'?" if close else ""
