"""MiniGrid tasks with the symbolic image as the whole observation.

MiniGrid's own observation is a Dict (``image`` 7x7x3 uint8, ``direction``, ``mission``
text). offbench's datasets use only the egocentric ``image`` (what ``ImgObsWrapper``
returns, as in D4RL's MiniGrid-FourRooms): a fixed-shape uint8 Box that flat arrays and
every agent take. Each variant is registered under an offbench id, so a dataset's
``env_id`` alone makes the same observation again at evaluation.

The image's values are MiniGrid's small integer codes (object 0-10, colour 0-5, state
0-2), not pixel intensities.
"""

from __future__ import annotations

import gymnasium

from offbench.envs.extras import require_extra
from offbench.errors import InvalidInputError

# offbench id -> (MiniGrid's id, its max_steps: MiniGrid's own episode limit, which the
# registered TimeLimit repeats so a dataset's env_spec records it)
MINIGRID_VARIANTS = {
    "offbench/MiniGrid-DoorKey-5x5-image-v0": ("MiniGrid-DoorKey-5x5-v0", 250),
    "offbench/MiniGrid-FourRooms-image-v0": ("MiniGrid-FourRooms-v0", 100),
}


def make_image_env(minigrid_id: str, **kwargs) -> gymnasium.Env:
    """MiniGrid's ``minigrid_id`` seen through ``ImgObsWrapper`` (the image alone)."""
    if minigrid_id not in {m for m, _ in MINIGRID_VARIANTS.values()}:
        # Only the ids registered above: kwargs come from a dataset's env_spec, and an id
        # like ``module:Env`` would make Gymnasium import that module.
        raise InvalidInputError(f"minigrid_id {str(minigrid_id)[:80]!r} is not one of "
                                f"offbench's MiniGrid variants "
                                f"({', '.join(m for m, _ in MINIGRID_VARIANTS.values())})")

    require_extra(minigrid_id)
    # Importing minigrid also registers its ids.
    from minigrid.wrappers import ImgObsWrapper  # lazy: optional extra offbench[minigrid]

    return ImgObsWrapper(gymnasium.make(minigrid_id, **kwargs).unwrapped)
