"""Shared helpers for the mirror tests: a small installed dataset, crafted mirror indexes, and
an HTTP mirror server on 127.0.0.1 that can honour Range (416 past the end), drop a transfer
halfway, flip a byte, answer 404 or stream without end."""

from __future__ import annotations

import hashlib
import http.server
import json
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


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def reindex(root: Path) -> dict:
    """Recompute every listed file's sha256 and size from the mirror's files (after crafting
    one), data files first so each manifest can name its data's new hash; returns the index."""
    root = Path(root)
    index = json.loads((root / "index.json").read_text())
    for entry in index["datasets"].values():
        files = entry["files"]
        data, manifest = root / files["data.h5"]["path"], root / files["manifest.json"]["path"]
        files["data.h5"].update(sha256=sha256(data), size=data.stat().st_size)
        m = json.loads(manifest.read_text())
        m["files"]["data.h5"].update(sha256=files["data.h5"]["sha256"],
                                     size=files["data.h5"]["size"])
        manifest.write_text(json.dumps(m, indent=2, sort_keys=True))
        files["manifest.json"].update(sha256=sha256(manifest), size=manifest.stat().st_size)
    (root / "index.json").write_text(json.dumps(index, indent=2, sort_keys=True))
    return index


class MirrorHandler(http.server.BaseHTTPRequestHandler):
    """Serves ``server.root`` with single-range support; misbehaves as ``server`` says."""

    def log_message(self, *args) -> None:  # keep test output clean
        pass

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        srv = self.server
        rel = self.path.lstrip("/")
        srv.requests.append((rel, self.headers.get("Range")))
        if rel in srv.endless:  # no Content-Length, bytes until the client goes away
            self.send_response(200)
            self.end_headers()
            try:
                while True:
                    self.wfile.write(b"\0" * 65536)
            except OSError:
                return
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
            if start >= len(data):
                self.send_error(416)
                return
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
        self.httpd.endless = set()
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
