"""Shared helpers for the mirror tests: a small installed dataset and an HTTP mirror server
on 127.0.0.1 that can honour Range, drop a transfer halfway, flip a byte or answer 404."""

from __future__ import annotations

import http.server
import socket
import threading
from pathlib import Path

import gymnasium as gym
import numpy as np

from offbench.collect.recorder import EpisodeRecorder
from offbench.data import store


def install_random_dataset(dataset_id: str, steps: int = 3000, seed: int = 0) -> Path:
    """Record ``steps`` random CartPole steps into the store (big enough to be chunked)."""
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(seed)
    rec = EpisodeRecorder()
    obs, _ = env.reset(seed=seed)
    rec.reset(obs)
    for t in range(steps):
        a = int(rng.integers(2))
        obs, r, term, trunc, _ = env.step(a)
        rec.step(a, r, obs, term, trunc)
        if term or trunc:
            obs, _ = env.reset()
            if t + 1 < steps:
                rec.reset(obs)
    return store.write_dataset(
        dataset_id, rec.arrays(), observation_space=env.observation_space,
        action_space=env.action_space,
        metadata={"env_id": "CartPole-v1", "ref_min_score": 22.0, "ref_max_score": 500.0},
    )


def store_snapshot() -> dict[str, bytes]:
    """Every file in the store except the lock, with its bytes (to prove nothing changed)."""
    root = store.datasets_root()
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".lock"}


class MirrorHandler(http.server.BaseHTTPRequestHandler):
    """Serves ``server.root`` with single-range support; misbehaves as ``server`` says."""

    def log_message(self, *args) -> None:  # keep test output clean
        pass

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        srv = self.server
        rel = self.path.lstrip("/")
        srv.requests.append((rel, self.headers.get("Range")))
        path = srv.root / rel
        if rel in srv.missing or not path.is_file():
            self.send_error(404)
            return
        data = path.read_bytes()
        if rel in srv.flip:
            data = bytearray(data)
            data[len(data) // 2] ^= 0xFF
            data = bytes(data)
        start, status = 0, 200
        rng = self.headers.get("Range")
        if rng and rng.startswith("bytes=") and not srv.ignore_range:
            start = int(rng[len("bytes="):].split("-")[0])
            status = 206
        body = data[start:]
        self.send_response(status)
        self.send_header("Content-Length", str(len(body)))
        if status == 206:
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        self.send_header("Accept-Ranges", "bytes")
        self.end_headers()
        if rel in srv.drop_once:
            srv.drop_once.discard(rel)
            self.wfile.write(body[: len(body) // 2])
            self.wfile.flush()
            self.close_connection = True
            self.connection.shutdown(socket.SHUT_RDWR)
            return
        self.wfile.write(body)


class MirrorServer:
    """A ThreadingHTTPServer on 127.0.0.1:0 in a daemon thread; use as a context manager."""

    def __init__(self, root: Path) -> None:
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), MirrorHandler)
        self.httpd.daemon_threads = True
        self.httpd.root = Path(root)
        self.httpd.requests = []
        self.httpd.drop_once = set()
        self.httpd.flip = set()
        self.httpd.missing = set()
        self.httpd.ignore_range = False
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __getattr__(self, name):
        return getattr(self.httpd, name)

    def __enter__(self) -> MirrorServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def closed_port() -> int:
    """A localhost port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
