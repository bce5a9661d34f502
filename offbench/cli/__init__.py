"""The ``offbench`` command line: parses, calls the library, renders. No logic lives here."""

from __future__ import annotations

import importlib
import importlib.util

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

# Each module adds its commands to `app` / `datasets_app` on import; commands of
# later layers register themselves when their module is present.
for _name in ("collect", "datasets", "mirror", "eval", "report"):
    if importlib.util.find_spec(f"offbench.cli.{_name}") is not None:
        importlib.import_module(f"offbench.cli.{_name}")


def main() -> None:
    """Console-script entry point."""
    app()
