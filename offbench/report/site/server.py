"""`offbench leaderboard serve`: the site on 127.0.0.1, for a local look (a static file
server from the standard library; nothing leaves the machine).

What it answers, and why:

- only regular files whose resolved path lies inside the served folder: a symlink that
  leaves it (``leak.txt -> /etc/passwd``), a FIFO or a device is a 404, so serving a
  folder never publishes more than the folder; a symlink inside it to a file inside it
  is served. A folder is its own ``index.html`` (held to the same rule), never a listing.
- only requests whose ``Host`` header names the address it listens on (``127.0.0.1``,
  ``localhost`` or ``[::1]`` with the port, on a loopback address); any other is a 421,
  so a web page that rebinds its own DNS name to 127.0.0.1 cannot read the site.
- ``..`` and its encodings never leave the folder (the standard library drops them).
"""

from __future__ import annotations

import errno
import functools
import ipaddress
import os
import socket
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from offbench.errors import InvalidInputError
from offbench.report.folders import COMMITTED_DIR, MARKER
from offbench.report.site import SITE

HOST = "127.0.0.1"
DEFAULT_PORT = 8000
INDEX = "index.html"


class SiteServer(ThreadingHTTPServer):
    """A threading server that knows the ``Host`` headers it answers."""

    allowed_hosts: frozenset[str] = frozenset()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{_bracketed(host)}:{port}/"


class _Handler(SimpleHTTPRequestHandler):
    quiet = False
    server: SiteServer

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the stdlib's name
        if not self.quiet:
            super().log_message(format, *args)

    def send_head(self):
        """GET and HEAD: the Host check, then the file check, then the standard reply."""
        host = (self.headers.get("Host") or "").strip().lower()
        if host not in self.server.allowed_hosts:
            self.send_error(HTTPStatus.MISDIRECTED_REQUEST,
                            f"this server answers only {' or '.join(sorted(self.server.allowed_hosts))}")
            return None
        if not self._servable(self.translate_path(self.path)):
            self.send_error(HTTPStatus.NOT_FOUND, "File not found")
            return None
        return super().send_head()

    def _servable(self, path: str) -> bool:
        """A regular file (a folder: its index.html) whose real path is inside the folder."""
        if os.path.isdir(path):
            path = os.path.join(path, INDEX)
        real, root = os.path.realpath(path), os.path.realpath(self.directory)
        return os.path.commonpath([real, root]) == root and os.path.isfile(real)

    def list_directory(self, path):
        self.send_error(HTTPStatus.NOT_FOUND, "File not found")  # never a listing
        return None


def _bracketed(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def allowed_hosts(names: tuple[str, ...], port: int) -> frozenset[str]:
    """The ``Host`` headers naming one of ``names`` (as given by --host, as bound) with
    ``port``; a loopback address adds ``localhost`` and its family's loopback. Without
    the port too on port 80, as browsers send it."""
    hosts = {n.lower() for n in names}
    for name in names:
        try:
            if ipaddress.ip_address(name).is_loopback:
                hosts |= {"localhost", "::1" if ":" in name else HOST}
        except ValueError:
            pass  # a name, not an address: that exact name only
    hosts = {_bracketed(h) for h in hosts}
    return frozenset({f"{h}:{port}" for h in hosts} | (hosts if port == 80 else set()))


def site_folder(path: str | Path) -> Path:
    """The site in ``path``: the folder itself if it has index.html, else ``path/site``."""
    path = Path(path)
    for folder in (path, path / SITE):
        if (folder / INDEX).is_file():
            return folder
    raise InvalidInputError(f"no site at {path} (no index.html there or in {path / SITE}); "
                            "build it with `offbench leaderboard build`, or pass --dir DIR")


def committed_site() -> Path | None:
    """The committed leaderboard's site in a checkout: ``leaderboards/site`` under the
    current folder, else under the repository this package runs from (a checkout with an
    editable install); it counts only with its ``COMMITTED.md`` and index.html. None for
    neither (an installed wheel run elsewhere)."""
    for root in (Path(COMMITTED_DIR), Path(__file__).resolve().parents[3] / COMMITTED_DIR):
        if (root / MARKER).is_file() and (root / SITE / INDEX).is_file():
            return root / SITE
    return None


def default_site(local: str | Path) -> tuple[Path, str | None]:
    """The site ``serve`` shows without --dir: the local build in ``local`` if it has one,
    else the committed leaderboard's (see ``folders.committed_site``), with a line saying
    so; neither is one line naming --dir and ``offbench leaderboard build``."""
    try:
        return site_folder(local), None
    except InvalidInputError:
        pass
    committed = committed_site()
    if committed is None:
        raise InvalidInputError(
            f"no local leaderboard at {local} and no committed one (leaderboards/site) in "
            "this checkout; build yours with `offbench leaderboard build`, or pass --dir DIR")
    return committed, f"no local leaderboard at {local}; serving the committed one at {committed}"


def make_server(directory: str | Path, port: int = DEFAULT_PORT, quiet: bool = False,
                host: str = HOST) -> SiteServer:
    """A server of ``directory`` bound to ``host``:``port`` (0: any free port), not yet
    serving; a busy port is one line naming another."""
    if not 0 <= port <= 65535:
        raise InvalidInputError(f"--port must be from 0 to 65535, got {port}")
    if host.strip("[]") in ("0.0.0.0", "::", ""):  # every address: no one Host to check
        raise InvalidInputError(f"--host {host!r} means every address of this machine; "
                                "name the one address clients use, or drop --host")
    host = host.strip("[]")
    handler = functools.partial(type("Handler", (_Handler,), {"quiet": quiet}),
                                directory=str(directory))
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    cls = type("Server", (SiteServer,), {"address_family": family})
    try:
        server = cls((host, port), handler)
    except OSError as exc:
        if exc.errno in (errno.EADDRINUSE, errno.EACCES):
            why = "in use" if exc.errno == errno.EADDRINUSE else "not allowed here"
            raise InvalidInputError(f"port {port} on {host} is {why}; pass another --port "
                                    "(--port 0 picks a free one)") from None
        if exc.errno == errno.EADDRNOTAVAIL or isinstance(exc, socket.gaierror):
            raise InvalidInputError(f"--host {host} is not an address of this machine; "
                                    f"drop --host to serve on {HOST}") from None
        raise
    server.allowed_hosts = allowed_hosts((host, server.server_address[0]),
                                         server.server_address[1])
    return server


def url_of(server: SiteServer) -> str:
    return server.url
