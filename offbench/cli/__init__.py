"""The ``offbench`` command line: parses, calls the library, renders. No logic lives here.

This entry module is the one place offbench imports its own modules lazily: each command's
module (and through it torch, the trainers, the report builders) loads only when that
command runs, so ``offbench --help`` and ``import offbench.cli`` stay fast. The modules
themselves import at the top, as everywhere else.
"""

from __future__ import annotations

import errno
import importlib
from typing import NamedTuple

import click
import typer
import typer.main
from typer.core import TyperGroup

from offbench.cli._common import fail
from offbench.errors import OffbenchError


class _Lazy(NamedTuple):
    modules: tuple[str, ...]  # imported, in order, before the command is built
    summary: str  # its line in `offbench --help` (a test holds it equal to the command's)


# Every command, in the order `offbench --help` lists them. Each module adds its commands
# to `app` on import.
_COMMANDS = {
    "collect": _Lazy(("offbench.cli.collect",), "Collect a dataset with a behaviour policy; "
                     "it becomes visible only when complete."),
    "download": _Lazy(("offbench.cli.mirror",), "Fetch a dataset from a mirror, verify its "
                      "sha256 and install it atomically."),
    "eval": _Lazy(("offbench.cli.eval",), "Train offline, evaluate periodically, write one "
                  "run directory per seed, print a table."),
    "compare": _Lazy(("offbench.cli.report",), "Side-by-side final scores with IQM CIs, "
                     "P(A beats B) and the CI of the difference."),
    "qerror": _Lazy(("offbench.cli.report",), "Grid world: Q error against exact Q* and Q_bc "
                    "per algorithm, in- and out-of-dataset (the paper's Table 1, beside its "
                    "own numbers), with coverage and policy maps."),
    "ope": _Lazy(("offbench.cli.ope",), "Offline policy evaluation: estimate trained "
                 "policies' values from the data alone (FQE, the agent's own initial-state "
                 "Q, TD error, action agreement), with exact errors on grid worlds."),
    "sweep": _Lazy(("offbench.cli.sweep",), "Train every cell (algorithm x dataset x seed "
                   "group x grid point) a protocol file names, into its runs folder, then "
                   "build its leaderboard and Q-error tables and the website, as "
                   "`offbench leaderboard build` does."),
    "submit": _Lazy(("offbench.cli.submit",), "Train a new method under a protocol file's "
                    "settings (the committed one by default: budget, evaluation, seeds, "
                    "per-dataset groups) into your own folder, never into leaderboards/, then "
                    "build a leaderboard there that puts its row beside the committed "
                    "baselines, like for like per dataset. A subset of datasets or seeds is "
                    "allowed and said in every table."),
    # publish (in mirror) joins the datasets group after the commands datasets defines
    "datasets": _Lazy(("offbench.cli.datasets", "offbench.cli.mirror"),
                      "List, inspect, verify, export and delete datasets."),
    "leaderboard": _Lazy(("offbench.cli.report",), "Build leaderboard tables, learning curves "
                         "and the website from recorded runs (default: runs/ into "
                         "runs/leaderboard/), and serve the website."),
}


class _Group(TyperGroup):
    """Builds a command on first use, and turns a user error raised anywhere below into
    one line and exit code 2."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [*_COMMANDS, *(n for n in super().list_commands(ctx) if n not in _COMMANDS)]

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in _COMMANDS and name not in self.commands:
            # A stand-in for the help listing; running a command goes through resolve_command.
            return click.Command(name, short_help=_COMMANDS[name].summary)
        return super().get_command(ctx, name)

    def resolve_command(self, ctx: click.Context, args: list[str]):
        name = args[0] if args else None
        if name in _COMMANDS and name not in self.commands:
            for module in _COMMANDS[name].modules:
                importlib.import_module(module)  # lazy: the CLI boundary (module docstring)
            self.commands.update(typer.main.get_group(app).commands)
        elif name is not None and name not in self.commands:
            # A typo: Typer's "did you mean" looks in self.commands, so every name goes in.
            self.commands.update({n: self.get_command(ctx, n) for n in _COMMANDS
                                  if n not in self.commands})
        return super().resolve_command(ctx, args)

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


@app.callback()
def _root() -> None:
    # A group with no command built yet still needs a callback to be a group.
    pass


def main() -> None:
    """Console-script entry point."""
    app()
