"""Action agreement: the share of the data's transitions where the policy takes the data's
action (d3rlpy's "discrete action match"). A selection score, not a value: it says how
close the policy stays to the behaviour, which is what keeps other estimates trustworthy."""

from __future__ import annotations

from typing import Any

import numpy as np

from offbench.ope.base import EstimateResult, policy_actions, rows


class ActionAgreement:
    name = "agree"
    needs_q = False
    estimates_value = False
    higher_is_better = True

    def estimate(self, policy: Any, dataset: Any, heldout: np.ndarray | None = None
                 ) -> EstimateResult:
        idx = rows(dataset, heldout)
        chosen = policy_actions(policy, np.asarray(dataset.observations)[idx])
        data = np.asarray(dataset.actions, dtype=np.int64)[idx]
        return EstimateResult(self.name, float(np.mean(chosen == data)),
                              details={"transitions": int(idx.size),
                                       "heldout": heldout is not None})
