"""The run protocol (how long to train, how often to evaluate), apart from the agent's
hyperparameters, and the bounds checked before any work starts.

Kept free of torch so the CLI can check its flags fast.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from offbench import fs
from offbench.agents import get_algo, make_config
from offbench.agents.config import MAX_EVAL_EPISODES, option, validate
from offbench.data.split import DEFAULT_FRACTION
from offbench.errors import InvalidInputError
from offbench.flags import flag_for
from offbench.runs.files import METRICS
from offbench.runs.settings import MAX_SEEDS, SPLITS
from offbench.train.precision import check_precision


def _check_precision(name: str, value: str) -> None:
    check_precision(value)


def _real(key: str, value: Any) -> float:
    """A float protocol field from a TOML number or a ``--set`` string."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    try:
        return float(str(value).strip())
    except ValueError:
        raise InvalidInputError(f"{flag_for(key)} must be a number, got {value!r}") from None


@dataclass(frozen=True)
class RunProtocol:
    """Updates to run and the evaluation cadence; the seeds stay a list beside it.

    Bounds are declared as the agents' options declare theirs (``option``), and checked
    by the same ``validate``: one style, one wording of every refusal.
    """

    num_updates: int = option(5000, "gradient updates per run", lo=1)
    eval_every: int = option(1000, "evaluate and checkpoint every this many updates", lo=1)
    eval_episodes: int = option(10, "greedy episodes per evaluation", lo=1,
                                hi=MAX_EVAL_EPISODES)
    log_every: int = option(100, f"updates averaged per {METRICS} line", lo=1)
    # "bf16": mixed precision (offbench.train.precision)
    precision: str = option("fp32", "fp32 or bf16", check=_check_precision)
    # Protocol v2's score apart from the curve; 0 (v1): none, and a run's config omits it.
    final_eval_episodes: int = option(
        0, "greedy episodes of one final evaluation after the last update, recorded apart "
        "from the curve with its standard error (0: none)", lo=0, hi=MAX_EVAL_EPISODES)
    # "train": the agent sees only the training episodes of the dataset's validation split
    # (offbench.data.split), so the held-out ones can select a policy (offbench ope)
    split: str = option("all", "train on all the data, or only on the training split",
                        choices=SPLITS)
    split_fraction: float = option(DEFAULT_FRACTION, "share of episodes held out (split = "
                                   "train)", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    split_seed: int = option(0, "the split's seed (split = train)", lo=0)

    def __post_init__(self) -> None:
        validate(self)
        if self.split == "all" and (self.split_fraction, self.split_seed) != (
                DEFAULT_FRACTION, 0):
            # One meaning per setting: with all the data trained on, no split exists.
            raise InvalidInputError(
                "split_fraction and split_seed apply only with split = train; drop them or "
                f"add {flag_for('split')} train")

    # The evaluation schedule, owned here: the train loop asks, the planner of pieces
    # cuts at the same points (every eval_every updates), the schema checks the last one.
    def evaluates_at(self, update: int) -> bool:
        """Whether the curve has an evaluation (and a checkpoint) after ``update``."""
        return update % self.eval_every == 0 or update == self.num_updates

    def final_eval_offset(self) -> int:
        """Where the final evaluation's starts begin past a run's first evaluation seed:
        right after the curve's ``eval_episodes``, so it replays none of their starts."""
        return self.eval_episodes

    @classmethod
    def from_overrides(cls, overrides: dict[str, Any] | None
                       ) -> tuple[RunProtocol, dict[str, Any]]:
        """(protocol, the agent's own overrides) from ``--set``-style overrides."""
        if "seed" in (overrides or {}):
            # Each run's config gets its seed from the seed list; a --set seed would be
            # overwritten in every run, so the user's number would silently mean nothing.
            seed = overrides["seed"]
            raise InvalidInputError(
                f"seed={seed} cannot be set as an option: each run's seed comes from --seeds "
                f"(seeds= in Python, seeds in a protocol file); drop it and pass --seeds {seed}")
        agent, mine, text, real = {}, {}, {}, {}
        kinds = {f.name: type(f.default) for f in dataclasses.fields(cls)}
        for key, value in (overrides or {}).items():
            kind = kinds.get(key)
            target = {int: mine, str: text, float: real}.get(kind, agent)
            target[key] = value
        try:
            parsed = {k: int(v) for k, v in mine.items()}
        except (TypeError, ValueError):
            key = next(k for k, v in mine.items() if not str(v).strip().lstrip("-").isdigit())
            raise InvalidInputError(
                f"{flag_for(key)} must be a positive integer, got {mine[key]!r}") from None
        return cls(**parsed, **{k: str(v).strip() for k, v in text.items()},
                   **{k: _real(k, v) for k, v in real.items()}), agent

    @classmethod
    def of_config(cls, config: Any) -> RunProtocol:
        """The protocol an (older) config carrying these fields asks for."""
        return cls(**{f.name: getattr(config, f.name) for f in dataclasses.fields(cls)
                      if hasattr(config, f.name)})

    def apply_to(self, config: Any) -> Any:
        """``config`` with its copies of the protocol fields (if any) set to this protocol."""
        fields = {f.name for f in dataclasses.fields(config)}
        return dataclasses.replace(config, **{k: v for k, v in dataclasses.asdict(self).items()
                                              if k in fields})


def resolve_options(algo: str, overrides: dict[str, Any] | None,
                    protocol: RunProtocol | None = None) -> tuple[RunProtocol, Any]:
    """(run protocol, agent config) that ``overrides`` ask for, every value checked: the
    one reading of ``--set``-style options, so a sweep can refuse a bad one before any
    cell starts, as ``run_seeds`` does before its first update."""
    asked, agent_over = RunProtocol.from_overrides(overrides)
    protocol = protocol or asked
    return protocol, protocol.apply_to(make_config(get_algo(algo), agent_over))


def check_seed_count(seeds) -> None:
    if len(seeds) > MAX_SEEDS:
        raise InvalidInputError(
            f"{len(seeds)} seeds is more than {MAX_SEEDS}; pass a smaller --seeds range")


def estimate_memory(config: Any, obs_dim: int, num_actions: int, transitions: int,
                    stack: int) -> int:
    """A generous upper estimate of one stacked run's bytes (float32 everywhere).

    The dataset once, then per seed: a batch of s, s' and its activations through a few
    networks forward and backward, and the weights with gradient and Adam's two moments.
    """
    batch = int(getattr(config, "batch_size", 256))
    hidden = [int(h) for h in getattr(config, "hidden", (256, 256))] or [1]
    widths = [obs_dim + num_actions, *hidden, num_actions]
    params = sum(a * b + b for a, b in zip(widths, widths[1:], strict=False))
    nets = 4  # Q, target, V, policy or RND: the most any built-in agent has
    activations = 2 * batch * sum(widths) * nets * 3  # s and s', forward + backward + temp
    per_seed = 4 * (batch * (2 * obs_dim + 3) + activations + params * nets * 4)
    return 4 * transitions * (2 * obs_dim + 3) + stack * per_seed


def check_memory(config: Any, obs_dim: int, num_actions: int, transitions: int,
                 stack: int) -> None:
    """Refuse a run whose estimate exceeds the memory available, before allocating it."""
    need, have = estimate_memory(config, obs_dim, num_actions, transitions, stack), \
        fs.available_memory()
    if have is not None and need > have:
        raise InvalidInputError(
            f"this run needs about {need / 2**30:.1f} GiB of memory but "
            f"{have / 2**30:.1f} GiB is available; use a smaller --set batch_size or hidden, "
            "or fewer stacked seeds (--stack-seeds off)")
