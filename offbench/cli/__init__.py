"""The ``offbench`` command line: parses, calls the library, renders. No logic lives here."""

from __future__ import annotations

import errno
import importlib

import typer
from typer.core import TyperGroup

from offbench.cli._common import fail
from offbench.errors import OffbenchError


class _Group(TyperGroup):
    """Turns a user error raised anywhere below into one line and exit code 2."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except OffbenchError as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            fail("interrupted; nothing half-written was left behind", code=130)
        except OSError as exc:
            if exc.errno not in _USER_ERRNOS:
                raise
            fail(_os_message(exc))


# Failures of the machine the user can fix (space, permissions, read-only mounts) get
# one line; any other OSError is a bug and keeps its traceback.
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS,
                errno.ENOTDIR, errno.EISDIR, errno.EMFILE, errno.ENAMETOOLONG}


def _os_message(exc: OSError) -> str:
    where = f" at {exc.filename}" if exc.filename else ""
    fix = {errno.ENOSPC: "free some disk space", errno.EDQUOT: "free some disk quota",
           errno.EROFS: "point OFFBENCH_HOME or --out at a writable disk"}.get(
        exc.errno, "check the path and its permissions")
    return f"{exc.strerror or exc}{where}; {fix} and run again (nothing half-written was kept)"


app = typer.Typer(
    cls=_Group,
    name="offbench",
    help="Offline RL with discrete actions: standard datasets, agents, leaderboards.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
datasets_app = typer.Typer(
    help="List, inspect, verify, export and delete datasets.", no_args_is_help=True
)
app.add_typer(datasets_app, name="datasets")

# Each module adds its commands to `app` / `datasets_app` on import.
for _name in ("collect", "datasets", "mirror", "eval", "report", "sweep", "submit"):
    importlib.import_module(f"offbench.cli.{_name}")


def main() -> None:
    """Console-script entry point."""
    app()
