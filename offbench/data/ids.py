"""Dataset ids: ``namespace/name-vN``, laid out on disk as Minari lays them out."""

from __future__ import annotations

import re
from dataclasses import dataclass

from offbench.errors import OffbenchError

_ID = re.compile(
    r"^(?:(?P<ns>[A-Za-z0-9_.\-]+(?:/[A-Za-z0-9_.\-]+)*)/)?(?P<name>[A-Za-z0-9_.\-]+?)-v(?P<v>\d+)$"
)


@dataclass(frozen=True)
class DatasetId:
    namespace: str | None
    name: str
    version: int

    def __str__(self) -> str:
        base = f"{self.name}-v{self.version}"
        return f"{self.namespace}/{base}" if self.namespace else base

    def with_version(self, version: int) -> DatasetId:
        return DatasetId(self.namespace, self.name, version)


def parse_id(dataset_id: str) -> DatasetId:
    """Parse ``namespace/name-vN``; a malformed id is a user error."""
    m = _ID.match(dataset_id.strip())
    if not m:
        raise OffbenchError(
            f"'{dataset_id}' is not a dataset id: use namespace/name-vN, "
            "e.g. offbench/cartpole/random-v0"
        )
    return DatasetId(m.group("ns"), m.group("name"), int(m.group("v")))
