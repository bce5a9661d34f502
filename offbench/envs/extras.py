"""Optional dependencies of environments: which extra an env id needs, checked before use.

Gymnasium reports a missing Box2D with its own install hint (``gymnasium[box2d]``) deep in
a traceback, and an unregistered ``MiniGrid-*`` id as unknown. offbench checks first and
says, in one line, which ``offbench`` extra to install. The check imports the dependency
itself, so it also catches a broken install (and a test can simulate one through
``sys.modules``).
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version

from offbench.errors import OffbenchError

# extra -> (the module it provides, what the env ids look like, in words)
EXTRAS = {
    "box2d": ("Box2D", "LunarLander"),
    "minigrid": ("minigrid", "MiniGrid"),
    "minatar": ("minatar", "MinAtar"),
}
# env-id name prefixes (namespace stripped) -> the extra they need
_PREFIXES = (("LunarLander", "box2d"), ("BipedalWalker", "box2d"), ("CarRacing", "box2d"),
             ("MiniGrid-", "minigrid"), ("BabyAI-", "minigrid"), ("MinAtar-", "minatar"))
# extra -> its distribution, for the extras whose version a dataset records. MinAtar's
# 1.0.15 wheel and its later source share one version number yet declare different
# observation dtypes, so its datasets name the version they were made with. (box2d and
# minigrid datasets were published without: recording it now would change their bytes.)
RECORDED_VERSIONS = {"minatar": "minatar"}


class MissingExtraError(OffbenchError, ImportError):
    """An environment (or a dataset's environment) needs an extra that is not installed."""


def extra_for(env_id: str) -> str | None:
    """The offbench extra ``env_id`` needs, or None."""
    name = env_id.rsplit("/", 1)[-1].rsplit(":", 1)[-1]
    return next((extra for prefix, extra in _PREFIXES if name.startswith(prefix)), None)


def extra_versions(env_id: str) -> dict[str, str]:
    """``{distribution: version}`` of the recorded extra ``env_id`` needs, if any."""
    dist = RECORDED_VERSIONS.get(extra_for(env_id) or "")
    if dist is None:
        return {}
    try:
        return {dist: version(dist)}
    except PackageNotFoundError:
        return {}


def require_extra(env_id: str) -> None:
    """Import the module ``env_id``'s extra provides; missing -> one line naming the pip."""
    extra = extra_for(env_id)
    if extra is None:
        return
    module = EXTRAS[extra][0]
    try:
        importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(
            f"{env_id} needs the '{module}' package, which is not installed: "
            f"pip install 'offbench[{extra}]'"
        ) from None
