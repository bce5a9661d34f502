"""What a run trains on: the whole dataset, or (``split = "train"``) only the training
episodes of its validation split (:func:`offbench.data.split.validation_split`).

The held-out episodes are cut out of the tensors before the first batch, so no sampler,
pre-training or probe can reach them: a batch index is an index into the training rows.
"""

from __future__ import annotations

import numpy as np
import torch

from offbench.agents.base import Transitions
from offbench.data.split import validation_split
from offbench.errors import InvalidInputError


def training_rows(dataset, protocol) -> np.ndarray | None:
    """The transition indices ``protocol`` trains on, ascending; None for all of them."""
    if protocol.split == "all":
        return None
    if not dataset.sha256:
        raise InvalidInputError(
            f"split = train needs the dataset's sha256 (the split is a hash of it), and "
            f"{dataset.id} has none: load it with offbench.load_dataset, or train on all")
    split = validation_split(dataset, protocol.split_fraction, protocol.split_seed)
    if split.train.size == 0 or split.heldout.size == 0:
        raise InvalidInputError(
            f"{dataset.id} has {dataset.num_episodes} episode(s): a split needs two or more; "
            "train on all the data")
    return split.train


def training_data(dataset, protocol, device: str | torch.device = "cpu") -> Transitions:
    """The dataset's tensors on ``device``, only the training rows under ``split = train``."""
    data = Transitions.from_dataset(dataset, device)
    rows = training_rows(dataset, protocol)
    if rows is None:
        return data
    idx = torch.as_tensor(rows, dtype=torch.int64, device=data.actions.device)
    return Transitions(*(x.index_select(0, idx) for x in (
        data.obs, data.actions, data.rewards, data.next_obs, data.terminated)))
