"""The on-disk format: one flat, chunked, gzip-compressed HDF5 file per dataset.

Arrays are stored contiguously (not one group per episode as Minari does): loading
is then a handful of vectorized reads. Each episode's final observation is stored
separately so next observations are exact at episode ends.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from offbench.errors import OffbenchError

FORMAT_NAME = "offbench-flat"
FORMAT_VERSION = 1
ARRAYS = (
    "observations",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "episode_starts",
    "final_observations",
)
_CHUNK_ROWS = 16384


def write_h5(path: Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> None:
    """Write the arrays and a JSON metadata attribute; byte-reproducible for equal input."""
    # track_times=False keeps the file bytes (and so its sha256) a pure function of the content.
    with h5py.File(path, "w", track_order=True) as f:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["metadata"] = json.dumps(metadata, sort_keys=True)
        for name in ARRAYS:
            a = np.ascontiguousarray(arrays[name])
            chunks = (min(_CHUNK_ROWS, max(1, a.shape[0])),) + a.shape[1:]
            f.create_dataset(
                name,
                data=a,
                chunks=chunks,
                compression="gzip",
                compression_opts=4,
                shuffle=True,
                track_times=False,
            )


def read_h5(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read every array in one read each; a damaged file is a user-facing error."""
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT_NAME:
                raise OffbenchError(
                    f"{path} is not an offbench dataset file (no '{FORMAT_NAME}' tag)"
                )
            metadata = json.loads(f.attrs["metadata"])
            arrays = {name: f[name][()] for name in ARRAYS}
    except OffbenchError:
        raise
    except (OSError, KeyError, ValueError) as exc:
        raise OffbenchError(
            f"dataset file {path} is damaged or truncated ({type(exc).__name__}); "
            "delete it with `offbench datasets delete ID` and download or collect it again"
        ) from None
    return arrays, metadata
