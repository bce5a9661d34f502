"""`offbench leaderboard serve`: the site on 127.0.0.1, for a local look (a static file
server from the standard library; nothing leaves the machine)."""

from __future__ import annotations

import errno
import functools
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from offbench.errors import InvalidInputError

HOST = "127.0.0.1"
DEFAULT_PORT = 8000


class _Handler(SimpleHTTPRequestHandler):
    quiet = False

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the stdlib's name
        if not self.quiet:
            super().log_message(format, *args)


def site_folder(path: str | Path) -> Path:
    """The site in ``path``: the folder itself if it has index.html, else ``path/site``."""
    from offbench.report.site import SITE

    path = Path(path)
    for folder in (path, path / SITE):
        if (folder / "index.html").is_file():
            return folder
    raise InvalidInputError(f"no site at {path} (no index.html there or in {path / SITE}); "
                            "build it with `offbench leaderboard build`, or pass --dir DIR")


def make_server(directory: str | Path, port: int = DEFAULT_PORT,
                quiet: bool = False) -> ThreadingHTTPServer:
    """A server of ``directory`` bound to 127.0.0.1:``port`` (0: any free port), not yet
    serving; a busy port is one line naming another."""
    if not 0 <= port <= 65535:
        raise InvalidInputError(f"--port must be from 0 to 65535, got {port}")
    handler = functools.partial(type("Handler", (_Handler,), {"quiet": quiet}),
                                directory=str(directory))
    try:
        return ThreadingHTTPServer((HOST, port), handler)
    except OSError as exc:
        if exc.errno in (errno.EADDRINUSE, errno.EACCES):
            why = "in use" if exc.errno == errno.EADDRINUSE else "not allowed here"
            raise InvalidInputError(f"port {port} on {HOST} is {why}; pass another --port "
                                    "(--port 0 picks a free one)") from None
        raise


def url_of(server: ThreadingHTTPServer) -> str:
    return f"http://{HOST}:{server.server_address[1]}/"
