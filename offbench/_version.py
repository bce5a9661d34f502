"""The installed offbench version, importable from every layer without the package's API."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("offbench")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+src"
