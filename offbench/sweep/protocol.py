"""A sweep's protocol file (TOML): what to train, checked whole before any cell runs.

    runs = "runs"                 # run folders, relative to this file
    tables = "."                  # leaderboard tables (relative to this file); omit: none
    algos = ["dql", "cql"]
    datasets = ["offbench/cartpole/dqlrnd-v0"]
    seeds = "0-4"                 # or a list of integers
    cell_seeds = 5                # seeds stacked in one cell (default: all of them)
    score = "last3"               # protocol v2's headline score: "last" or "last3"; omit: v1

    [settings]                    # every cell: run protocol keys and agent options
    num_updates = 10000
    lr = [1e-4, 3e-4]             # a list is a grid: one cell per value

    [algo.cql]                    # only cql's cells (its options only)
    cql_alpha = 0.5

    [[group]]                     # some datasets' own settings (and their Q-error tables)
    datasets = ["offbench/gridworld/full-v1"]
    qerror = true
    settings = { eval_episodes = 1, target_update = "polyak" }

Precedence: settings < group < algo < ``--set``. A setting in [settings] or a group applies
to the algorithms that have it (BC has no ``target_update``); a key none of them has is a
typo. Every problem is one line naming the file and the key (:class:`InvalidInputError`).
"""

from __future__ import annotations

import dataclasses
import itertools
import tomllib
from pathlib import Path
from typing import Any

from offbench.agents import config_class, config_options, get_algo, is_registered
from offbench.data import known_ids
from offbench.errors import InvalidInputError, OffbenchError, did_you_mean
from offbench.fs import FileTooLargeError, NotRegularFileError, read_regular
from offbench.runs.scores import SCORE_RULES
from offbench.sweep.cells import Cell
from offbench.train import parse_seeds
from offbench.train.protocol import RunProtocol, resolve_options

_TOP = {"runs", "tables", "algos", "datasets", "seeds", "cell_seeds", "window", "committed",
        "score", "settings", "algo", "group"}
_GROUP = {"name", "datasets", "qerror", "settings"}


@dataclasses.dataclass(frozen=True)
class Group:
    """Datasets that share settings (e.g. the grid world's)."""

    name: str
    datasets: tuple[str, ...]
    qerror: bool
    settings: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class SweepProtocol:
    """A loaded, checked protocol file; paths are absolute (resolved against the file)."""

    path: Path
    runs: Path
    tables: Path | None
    algos: tuple[str, ...]
    datasets: tuple[str, ...]
    seeds: tuple[int, ...]
    cell_seeds: int | None
    window: int
    committed: bool
    settings: dict[str, Any]
    algo_settings: dict[str, dict[str, Any]]
    groups: tuple[Group, ...]
    forced: dict[str, Any]  # the command line's --set / --steps: over everything
    # Protocol v2's headline score ("last" or "last3"); None: a v1 file, v1's tables.
    score: str | None = None

    def group_of(self, dataset_id: str) -> Group | None:
        return next((g for g in self.groups if dataset_id in g.datasets), None)

    def settings_for(self, algo: str, dataset_id: str) -> dict[str, Any]:
        """Every setting of one algorithm x dataset (grid lists still unexpanded), each
        restricted to the keys the algorithm has."""
        group = self.group_of(dataset_id)
        merged = {**self.settings, **(group.settings if group else {}),
                  **self.algo_settings.get(algo, {}), **self.forced}
        known = option_names(algo)
        return {k: v for k, v in merged.items() if k in known}


def option_names(algo: str) -> set[str]:
    """The run protocol's keys and the algorithm's options (what ``--set`` takes)."""
    return ({f.name for f in dataclasses.fields(RunProtocol)}
            | {o["name"] for o in config_options(config_class(get_algo(algo)))})


class _Where:
    """Builds the one-line errors: the file, the key, the problem, the fix."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def error(self, key: str, problem: str) -> InvalidInputError:
        return InvalidInputError(f"{self.path}: {key}: {problem}")

    def unknown(self, key: str, known, what: str) -> InvalidInputError:
        hint = did_you_mean(key.rsplit(".", 1)[-1], known)
        return self.error(key, f"unknown {what}.{hint or ' Known: ' + ', '.join(sorted(known))}")


# A protocol is a page of TOML; anything bigger is the wrong file (or /dev/zero's cousin).
MAX_PROTOCOL_BYTES = 1 << 20


def read_protocol(path: str | Path) -> dict[str, Any]:
    """The file's TOML, or one line saying why not. A protocol file is data people share,
    read like every other input file: a regular file (a link to one is fine), never a
    device, FIFO or folder (not waited on), at most :data:`MAX_PROTOCOL_BYTES`."""
    p = Path(path)
    try:
        raw = read_regular(p, MAX_PROTOCOL_BYTES, follow_symlinks=True)
    except NotRegularFileError:
        raise InvalidInputError(f"protocol file {p} is not a regular file (a device, FIFO or "
                                "folder); pass a TOML file to --protocol") from None
    except FileTooLargeError:
        raise InvalidInputError(f"protocol file {p} is over the {MAX_PROTOCOL_BYTES >> 20} MiB "
                                "cap for protocol files; pass the protocol's TOML file") from None
    except OSError as exc:
        raise InvalidInputError(f"cannot read protocol file {p} ({exc.strerror or exc}); "
                                "pass an existing --protocol FILE") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise InvalidInputError(f"{p}: not UTF-8 text, so not a TOML protocol file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"{p}: not valid TOML ({exc})") from None
    except RecursionError:
        raise InvalidInputError(f"{p}: not valid TOML (nested too deeply)") from None


def load_protocol(path: str | Path, overrides: dict[str, Any] | None = None,
                  allow_import: bool = False) -> SweepProtocol:
    """Read and check a protocol file; ``overrides`` are the CLI's (``algos``,
    ``datasets``, ``seeds`` as lists, ``num_updates``, ``sets``: a dict). The file's
    ``algos`` may name ``package.module:Class`` only with ``allow_import``; the command
    line's own ``--algos`` is what the user typed, as ``offbench eval --algo`` takes it."""
    p = Path(path).absolute()
    doc, where, over = read_protocol(p), _Where(p), dict(overrides or {})
    for key in doc:
        if key not in _TOP:
            raise where.unknown(key, _TOP, "key")
    algos = _algos(over.get("algos") or _file_algos(doc, where, allow_import), where)
    groups = tuple(_group(g, i, where, algos)
                   for i, g in enumerate(_tables(doc, "group", where)))
    datasets = over.get("datasets") or list(dict.fromkeys(
        _list(doc, "datasets", where, str, required=not groups)
        + [d for g in groups for d in g.datasets]))
    _check_datasets(datasets, where)
    settings = _settings(doc.get("settings", {}), "settings", where, algos)
    forced = _settings(_typed({**over.get("sets", {}), **(
        {"num_updates": over["num_updates"]} if over.get("num_updates") is not None else {})}),
        "--set", where, algos)
    # A table of an algorithm the file lists but --algos leaves out is valid and unused.
    listed = doc.get("algos") if isinstance(doc.get("algos"), list) else []
    algo_settings = _algo_settings(doc.get("algo", {}), algos, where,
                                   [a for a in listed if isinstance(a, str)])
    proto = SweepProtocol(
        path=p, runs=p.parent / _text(doc, "runs", where, "runs"),
        tables=p.parent / doc["tables"] if _text(doc, "tables", where, "") else None,
        algos=tuple(algos), datasets=tuple(datasets),
        seeds=tuple(over.get("seeds") or _seeds(doc.get("seeds", "0-4"), where)),
        cell_seeds=_positive(doc, "cell_seeds", where, None),
        window=_positive(doc, "window", where, 5), committed=_flag(doc, "committed", where),
        settings=settings, algo_settings=algo_settings, groups=groups, forced=forced,
        score=_score_rule(doc, where))
    _check_values(proto, where)
    return proto


def _score_rule(doc: dict, where: _Where) -> str | None:
    """The file's ``score`` rule; a file without one is v1's (the last evaluation)."""
    value = doc.get("score")
    if value is not None and value not in SCORE_RULES:
        raise where.error("score", f"expected one of {', '.join(SCORE_RULES)} (the headline "
                          f"score: the last evaluation, or the mean of the last 3), got {value!r}")
    return value


def _check_values(proto: SweepProtocol, where: _Where) -> None:
    """Every cell's settings parsed as its run will parse them (an ``lr = "x"`` is this
    file's mistake, one line now, not a failed cell after the sweep has started)."""
    seen = set()
    for cell in cells_of(proto):
        key = (cell.algo, repr(sorted(cell.settings.items())))
        if key in seen:
            continue
        seen.add(key)
        try:
            resolve_options(cell.algo, cell.settings)
        except InvalidInputError as exc:
            raise where.error(f"settings of {cell.algo}", str(exc)) from None


def _typed(sets: dict[str, Any]) -> dict[str, Any]:
    """The command line's budgets as integers (the rest the agent config parses)."""
    return {k: int(v) if k in _BUDGETS and str(v).strip().lstrip("-").isdigit() else v
            for k, v in sets.items()}


def _tables(doc: dict, key: str, where: _Where) -> list[dict]:
    value = doc.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise where.error(key, "expected [[group]] tables")
    return value


def _list(doc: dict, key: str, where: _Where, kind: type, required: bool = True) -> list:
    value = doc.get(key)
    if value is None and not required:
        return []
    if not isinstance(value, list) or not value or not all(isinstance(v, kind) for v in value):
        raise where.error(key, f"expected a non-empty list of {kind.__name__}s")
    return value


def _text(doc: dict, key: str, where: _Where, default: str,
          what: str = "a path relative to the protocol file") -> str:
    value = doc.get(key, default)
    if not isinstance(value, str):
        raise where.error(key, f"expected a string ({what}), got {value!r}")
    return value


def _flag(doc: dict, key: str, where: _Where) -> bool:
    value = doc.get(key, False)
    if not isinstance(value, bool):
        raise where.error(key, f"expected true or false, got {value!r}")
    return value


def _positive(doc: dict, key: str, where: _Where, default: int | None) -> int | None:
    value = doc.get(key, default)
    if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                              or value <= 0):
        raise where.error(key, f"must be a positive integer, got {value!r}")
    return value


def _seeds(value: Any, where: _Where) -> list[int]:
    if isinstance(value, list) and value and all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        return list(dict.fromkeys(value))
    if isinstance(value, str):
        try:
            return parse_seeds(value)
        except InvalidInputError as exc:
            raise where.error("seeds", str(exc)) from None
    raise where.error("seeds", "expected a range like \"0-4\" or a list of integers >= 0")


def _algos(names: list[str], where: _Where) -> list[str]:
    for name in names:
        try:
            get_algo(name)
        except OffbenchError as exc:
            raise where.error("algos", str(exc)) from None
    return list(dict.fromkeys(names))


def _file_algos(doc: dict, where: _Where, allow_import: bool) -> list[str]:
    """The file's algorithms, refused before anything is imported when one is an import
    path (a shared file must not run code on a --dry-run) and the user did not opt in."""
    names = _list(doc, "algos", where, str)
    for name in names:
        if ":" in name and not allow_import and not is_registered(name):
            raise where.error("algos", f"'{name}' is an import path, not a registered "
                              "algorithm; a protocol file imports no code unless you pass "
                              "--allow-import (only for a file you trust)")
    return names


def _check_datasets(datasets: list[str], where: _Where) -> None:
    """Known without loading: installed, in the catalog (downloaded on first use), Minari."""
    known = known_ids()
    for did in datasets:
        if did not in known:
            raise where.error("datasets", f"unknown dataset '{did}'.{did_you_mean(did, known)} "
                              "`offbench datasets list` shows what is available")


def _group(doc: dict, i: int, where: _Where, algos: list[str]) -> Group:
    key = f"group[{i}]"
    for k in doc:
        if k not in _GROUP:
            raise where.unknown(f"{key}.{k}", _GROUP, "group key")
    sub = _Sub(where, key)
    return Group(name=_text(doc, "name", sub, f"group{i}", "the group's name"),
                 datasets=tuple(_list(doc, "datasets", sub, str)),
                 qerror=_flag(doc, "qerror", sub),
                 settings=_settings(doc.get("settings", {}), f"{key}.settings", where, algos))


class _Sub(_Where):
    """Errors inside a table name the table: group[0].datasets."""

    def __init__(self, parent: _Where, prefix: str) -> None:
        super().__init__(parent.path)
        self.prefix = prefix

    def error(self, key: str, problem: str) -> InvalidInputError:
        return super().error(f"{self.prefix}.{key}", problem)


def _raw_table(value: Any, key: str, where: _Where) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise where.error(key, "expected a table of key = value settings")
    return dict(value)


def _settings(value: Any, key: str, where: _Where, algos: list[str]) -> dict[str, Any]:
    """Shared settings: each key must be an option of at least one algorithm."""
    table = _raw_table(value, key, where)
    known = set().union(*(option_names(a) for a in algos))
    for k, v in table.items():
        if k not in known:
            raise where.unknown(f"{key}.{k}", known, f"option of {', '.join(algos)}")
        _check_value(v, f"{key}.{k}", where)
    return table


def _algo_settings(value: Any, algos: list[str], where: _Where,
                   listed: list[str]) -> dict[str, dict]:
    out = {}
    for algo, table in _raw_table(value, "algo", where).items():
        if algo not in algos and algo in listed:
            continue
        if algo not in algos:
            raise where.unknown(f"algo.{algo}", algos, "algorithm (not in algos)")
        known = option_names(algo)
        table = _raw_table(table, f"algo.{algo}", where)
        for k, v in table.items():
            if k not in known:
                raise where.unknown(f"algo.{algo}.{k}", known, f"option of {algo}")
            _check_value(v, f"algo.{algo}.{k}", where)
        out[algo] = table
    return out


# The run protocol's budgets: a zero or negative one is refused here, naming its key.
_BUDGETS = ("num_updates", "eval_every", "eval_episodes", "log_every")


def _check_value(value: Any, key: str, where: _Where) -> None:
    if key.rsplit(".", 1)[-1] in _BUDGETS:
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise where.error(key, f"must be a positive integer, got {v!r}")
    if isinstance(value, list) and (not value or any(isinstance(v, list | dict) for v in value)):
        raise where.error(key, "a grid is a non-empty list of plain values (write a tuple "
                          "option like hidden as a string: \"64,64\")")
    if isinstance(value, dict):
        raise where.error(key, "expected a value or a list of values (a grid)")


def grid_points(settings: dict[str, Any]) -> list[dict[str, Any]]:
    """The settings with each list value expanded: one dict per grid point."""
    keys = [k for k, v in settings.items() if isinstance(v, list)]
    if not keys:
        return [dict(settings)]
    return [{**settings, **dict(zip(keys, combo, strict=True))}
            for combo in itertools.product(*(settings[k] for k in keys))]


def grid_label(settings: dict[str, Any], point: dict[str, Any]) -> str:
    """A grid point's folder name, e.g. ``alpha=0.5,lr=0.0003`` ('' without a grid)."""
    keys = sorted(k for k, v in settings.items() if isinstance(v, list))
    return ",".join(f"{k}={point[k]}".replace("/", "_") for k in keys)


def cells_of(proto: SweepProtocol) -> list:
    """Every cell of the protocol, dataset by dataset (a worker then reuses its loaded
    dataset for the next algorithm), seeds in groups of ``cell_seeds``."""
    size = proto.cell_seeds or len(proto.seeds)
    groups = [proto.seeds[i:i + size] for i in range(0, len(proto.seeds), size)]
    out = []
    for did in proto.datasets:
        for algo in proto.algos:
            settings = proto.settings_for(algo, did)
            for point in grid_points(settings):
                out += [Cell(algo, did, tuple(g), point, grid_label(settings, point))
                        for g in groups]
    return out
