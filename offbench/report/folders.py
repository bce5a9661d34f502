"""Where report commands read and write by default, and the committed leaderboard they
never touch unless told to.

Runs default to ``offbench.train.DEFAULT_RUNS`` (what ``offbench eval`` writes), tables
to ``<runs>/leaderboard``: beside the runs they summarize, so the tables' relative links
to the runs' configs stay short and the pair moves as one folder, and inside a folder
that is not committed (``/runs/`` is git-ignored).

The committed leaderboard is recognised by a marker file, ``COMMITTED.md``, that the
recorded regeneration (``offbench sweep --protocol leaderboards/protocol.toml``, whose
protocol says ``committed = true``) writes into its output folder.
A folder is committed when it or any folder above it holds the marker: the committed
runs (``leaderboards/runs``) are protected with their tables. A name on disk, not a
path pattern, so a checkout under any name, a copy or a test's temp folder behaves the
same. Two rules:

- tables go into a committed folder only when ``--out`` names it (a default that lands
  there is refused);
- report commands never train into a committed runs folder (only the regeneration's
  ``offbench sweep`` does).

Folders the user owns: offbench writes tables and the website only into a folder that is
missing, empty, or carries its own marker ``.offbench-leaderboard`` (written into every
folder it builds into) or ``COMMITTED.md`` (the committed leaderboard, which predates the
marker). A folder holding anything else is the user's: ``--out`` there is refused in one
line before anything is written, so a README or a site/ of theirs is never replaced.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from offbench.errors import InvalidInputError
from offbench.fs import atomic_write, make_dirs

MARKER = "COMMITTED.md"
TABLES = "leaderboard"  # the default tables folder inside a runs folder
OWNED = ".offbench-leaderboard"  # in every folder offbench builds tables into
OWNED_TEXT = ("offbench builds leaderboard tables and the website into this folder "
              "(`offbench leaderboard build`) and may replace any file in it.\n")
COMMITTED_DIR = "leaderboards"  # the committed leaderboard in a checkout
REGENERATE = "offbench sweep --protocol leaderboards/protocol.toml"
PACK = "offbench leaderboard pack --runs leaderboards/runs --drop-checkpoints"
MARKER_TEXT = (
    "# Committed leaderboard\n\n"
    f"This folder is the committed leaderboard, regenerated end to end by `{REGENERATE}`,\n"
    f"then `{PACK}`:\n"
    "the sweep trains new runs as plain folders in `runs/`, and pack merges them into one\n"
    "archive per dataset (`runs/<dataset>.tar.gz`, each one's sha256 in `runs/index.json`),\n"
    "which every report command reads as it reads folders.\n"
    "offbench writes tables here only when `--out` names this folder, and its report\n"
    "commands (`compare --run-missing`, `qerror`) never train runs into it. Build your own\n"
    "tables with `offbench leaderboard build` (runs from `runs/`, tables into\n"
    "`runs/leaderboard/`).\n"
)


def committed_root(path: str | Path) -> Path | None:
    """The nearest folder at or above ``path`` holding the marker, else None."""
    p = Path(path).absolute()
    for folder in (p, *p.parents):
        if (folder / MARKER).is_file():
            return folder
    return None


def mark_committed(out: str | Path) -> Path:
    """Write the marker into ``out`` (the recorded regeneration does, nothing else)."""
    marker = Path(out) / MARKER
    atomic_write(marker, MARKER_TEXT)
    return marker


def tables_folder(runs: str | Path, out: str | Path | None) -> Path:
    """``out`` as named, or ``<runs>/leaderboard``; a default inside a committed folder is
    refused in one line (naming ``--out`` is how one asks for it)."""
    if out is not None:
        return Path(out)
    default = Path(runs) / TABLES
    root = committed_root(default)
    if root is not None:
        raise InvalidInputError(
            f"--out defaults to {default}, inside the committed leaderboard {root} "
            f"(it holds {MARKER}); pass --out DIR for your tables, or --out {root} to "
            f"rewrite the committed tables on purpose (as {REGENERATE} does)"
        )
    return default


def check_can_train(runs_dir: str | Path, todo: list[str], what: str) -> None:
    """Refuse to train ``todo`` (run names) into a committed runs folder."""
    root = committed_root(runs_dir)
    if todo and root is not None:
        raise InvalidInputError(
            f"{what} would train {todo[0]}{' and more' if len(todo) > 1 else ''} into "
            f"{runs_dir}, inside the committed leaderboard {root} (it holds {MARKER}); "
            "drop --runs to train into runs/ (the default), or pass another --runs folder"
        )


def check_owned(out: str | Path, keep: Iterable[str | Path] = (), flag: str = "--out") -> None:
    """Refuse ``out`` when it holds files offbench did not write: it must be missing,
    empty, or hold :data:`OWNED` or :data:`MARKER`. ``keep``: paths that may be there
    already (the runs folder read, the protocol file), so they do not make it foreign."""
    out = Path(out)
    if not out.is_dir() or (out / OWNED).is_file() or (out / MARKER).is_file():
        return  # missing: made here; a file: check_writable names it
    kept = {os.path.realpath(p) for p in keep}
    # the marker or its temp file: another build is marking this folder right now (the
    # marker may appear between the check above and this listing)
    foreign = sorted(e.name for e in os.scandir(out) if os.path.realpath(e.path) not in kept
                     and e.name != OWNED and not e.name.startswith(f".{OWNED}."))
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise InvalidInputError(
            f"{flag} {out} holds files offbench did not write ({shown}); name an empty or "
            f"new folder (offbench writes only into folders it marked with {OWNED})")


def claim_folder(out: str | Path, keep: Iterable[str | Path] = (), flag: str = "--out") -> Path:
    """:func:`check_owned`, then make ``out`` and mark it as offbench's."""
    check_owned(out, keep, flag)
    out = make_dirs(out)
    # the committed leaderboard is known by its own marker; it is never re-marked
    if not (out / OWNED).is_file() and not (out / MARKER).is_file():
        atomic_write(out / OWNED, OWNED_TEXT)
    return out

