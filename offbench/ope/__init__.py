"""Offline policy evaluation: estimate a trained policy's value from the data alone.

Layer: above data, agents, envs and train (it reads run folders), below report and cli.
Each estimator is one module behind :class:`~offbench.ope.base.Estimator`; the registry
(:mod:`offbench.ope.registry`) finds built-ins and users' own (entry-point group
``offbench.ope``).
"""

from offbench.ope.base import EstimateResult, Estimator
from offbench.ope.registry import estimator_names, get_estimator, register

__all__ = ["EstimateResult", "Estimator", "estimator_names", "get_estimator", "register"]
