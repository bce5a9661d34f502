"""The budget ladder and the sensitivity study in numbers: rankings across budgets.

The input is each variant's normalized scores per dataset, one row per seed and one
column per budget (the runs' own evaluations at 10k, 30k, 100k updates: with a constant
learning rate and seeded sampling the first updates of a long run are a short run's).

- per dataset, per quality level (the dataset name's level: ``medium`` of
  ``offbench/cartpole/medium-v0``) and per environment family: the IQM at each budget
  (pooled over datasets and seeds where there are several, rliable's aggregate IQM);
- per dataset and family: the ranking at each budget, the pairs whose order differs from
  the last budget's, and Kendall's tau-b between the two rankings;
- the budget rule: per family, the smallest budget whose ranking agrees with the last
  one (tau >= 0.8), under a cost cap on the full regeneration (:func:`choose_budgets`);
- the sensitivity table and its selection rule (:func:`sensitivity`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from offbench.report import stats

TAU_AGREES = 0.8
# Environment families: a budget may differ per family; the rest are their own family.
FAMILIES = {"cartpole": "classic", "mountaincar": "classic", "acrobot": "classic",
            "lunarlander": "box2d", "gridworld": "gridworld"}


def family_of(dataset_id: str) -> str:
    env = dataset_id.split("/")[-2] if dataset_id.count("/") >= 1 else dataset_id
    return FAMILIES.get(env, env.split("-")[0])


def level_of(dataset_id: str) -> str:
    """``offbench/cartpole/medium-v0`` -> ``medium``."""
    return dataset_id.rsplit("/", 1)[-1].rsplit("-v", 1)[0]


def kendall_tau(x: Sequence[float], y: Sequence[float]) -> float:
    """Kendall's tau-b of paired values (ties count for neither side); nan when one side
    is all ties, so that it orders nothing."""
    conc = disc = tie_x = tie_y = 0
    for i, j in itertools.combinations(range(len(x)), 2):
        dx, dy = np.sign(x[i] - x[j]), np.sign(y[i] - y[j])
        if dx == 0 and dy == 0:
            continue
        if dx == 0:
            tie_x += 1
        elif dy == 0:
            tie_y += 1
        elif dx == dy:
            conc += 1
        else:
            disc += 1
    denom = math.sqrt((conc + disc + tie_x) * (conc + disc + tie_y))
    return (conc - disc) / denom if denom else float("nan")


def ranking(values: Mapping[str, float]) -> list[str]:
    """Best first; equal values keep the given order."""
    return sorted(values, key=lambda k: -values[k])


def swaps(a: Mapping[str, float], b: Mapping[str, float]) -> list[str]:
    """The pairs ordered strictly one way by ``a`` and strictly the other by ``b``."""
    return [f"{p}/{q}" for p, q in itertools.combinations(a, 2)
            if (a[p] - a[q]) * (b[p] - b[q]) < 0]


@dataclass(frozen=True)
class Ladder:
    """scores[variant][dataset]: an array (seeds, len(points)) of normalized scores."""

    points: tuple[int, ...]
    scores: dict[str, dict[str, np.ndarray]]

    @property
    def variants(self) -> list[str]:
        return list(self.scores)

    @property
    def datasets(self) -> list[str]:
        return list(dict.fromkeys(d for per in self.scores.values() for d in per))

    def pooled_iqm(self, datasets: Sequence[str]) -> dict[str, list[float]]:
        """Per variant, the IQM over every (dataset, seed) of ``datasets``, per point."""
        return {v: [float(stats.iqm(np.concatenate([self.scores[v][d][:, k] for d in datasets])))
                    for k in range(len(self.points))] for v in self.variants}


def compare_points(iqm: Mapping[str, Sequence[float]], points: Sequence[int]) -> dict:
    """A group's IQMs per point -> its rankings, the swaps and tau against the last point."""
    at = [{v: vals[k] for v, vals in iqm.items()} for k in range(len(points))]
    final = at[-1]
    tau = [kendall_tau(list(a.values()), list(final.values())) for a in at]
    return {"iqm": {v: [round(x, 2) for x in vals] for v, vals in iqm.items()},
            "ranking": {str(p): ranking(a) for p, a in zip(points, at, strict=True)},
            "swaps": {str(p): swaps(a, final) for p, a in zip(points, at, strict=True)},
            "tau": {str(p): None if math.isnan(t) else round(t, 3)
                    for p, t in zip(points, tau, strict=True)}}


def ladder_tables(ladder: Ladder) -> dict:
    """The study's JSON: per dataset, per quality level and per family."""
    groups = {"dataset": {d: [d] for d in ladder.datasets}, "level": {}, "family": {}}
    for d in ladder.datasets:
        groups["level"].setdefault(level_of(d), []).append(d)
        groups["family"].setdefault(family_of(d), []).append(d)
    doc = {"points": list(ladder.points), "variants": ladder.variants,
           "datasets": ladder.datasets,
           # every seed's score at every point: the tables rebuild (and a bootstrap runs)
           # from this file alone, without the runs
           "scores": {v: {d: x.tolist() for d, x in per.items()}
                      for v, per in ladder.scores.items()}}
    for kind, members in groups.items():
        doc[f"per_{kind}"] = {name: {"datasets": ds, **compare_points(
            ladder.pooled_iqm(ds), ladder.points)} for name, ds in members.items()}
    return doc


def choose_budgets(family_tau: Mapping[str, Mapping[int, float | None]],
                   cost_s: Callable[[dict[str, int]], float], cap_s: float | None,
                   threshold: float = TAU_AGREES) -> dict:
    """Per family, the smallest budget whose tau against the last budget is >= threshold.

    If that assignment costs more than ``cap_s`` (``cost_s``: the full regeneration's
    estimated wall seconds for a budget per family), the best assignment that fits: the
    highest smallest tau over the families, then the highest mean tau, then the cheapest.
    If none fits, the cheapest. Families whose budget does not agree are listed: the
    docs must call their conclusions budget-dependent.
    """
    fams = list(family_tau)

    def tau(f: str, b: int) -> float:
        t = family_tau[f][b]
        return -1.0 if t is None else t  # a ranking that orders nothing agrees with none

    agree = {f: min((b for b in family_tau[f] if tau(f, b) >= threshold),
                    default=max(family_tau[f])) for f in fams}
    picked, cost, why = agree, cost_s(agree), "smallest budget with tau >= threshold"
    if cap_s is not None and cost > cap_s:
        combos = list(itertools.product(*(sorted(family_tau[f]) for f in fams)))
        costs = {c: cost_s(dict(zip(fams, c, strict=True))) for c in combos}
        fits = [c for c in combos if costs[c] <= cap_s]
        if fits:
            best = max(fits, key=lambda c: (min(tau(f, b) for f, b in zip(fams, c, strict=True)),
                                            sum(tau(f, b) for f, b in zip(fams, c, strict=True)),
                                            -costs[c]))
            why = "over the cap: the best-agreeing assignment that fits"
        else:
            best = min(combos, key=lambda c: costs[c])
            why = "nothing fits the cap: the cheapest assignment"
        picked, cost = dict(zip(fams, best, strict=True)), costs[best]
    return {"budgets": picked, "estimated_wall_s": round(cost, 1), "cap_s": cap_s,
            "within_cap": cap_s is None or cost <= cap_s, "rule": why, "threshold": threshold,
            "budget_dependent": [f for f in fams if tau(f, picked[f]) < threshold]}


def sensitivity(scores: Mapping[str, Mapping[str, np.ndarray]],
                grid: Mapping[str, Sequence[tuple[str, str, object]]],
                defaults: Mapping[tuple[str, str], object] | None = None) -> dict:
    """The sensitivity table and the selection rule: the best mean normalized score over
    the tuning datasets (every dataset x seed, equally weighted); a tie keeps the default.

    ``scores[label][dataset]``: one value per seed; ``grid[algo]``: (label, option, value)
    per grid point of that algorithm (one option varied at a time).
    """
    out = {}
    for algo, points in grid.items():
        by_option: dict[str, list] = {}
        for label, opt, value in points:
            per = scores[label]
            by_option.setdefault(opt, []).append({
                "value": value, "label": label,
                "mean": round(float(np.mean(np.concatenate(list(per.values())))), 2),
                "iqm": round(float(stats.iqm(np.concatenate(list(per.values())))), 2),
                "per_dataset": {d: round(float(np.mean(s)), 2) for d, s in per.items()}})
        out[algo] = {}
        for opt, rows in by_option.items():
            default = (defaults or {}).get((algo, opt))
            best = max(rows, key=lambda r: (r["mean"], r["value"] == default))
            means = [r["mean"] for r in rows]
            out[algo][opt] = {"rows": rows, "selected": best["value"], "default": default,
                              "spread": round(max(means) - min(means), 2)}
    return out


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def ladder_markdown(doc: dict) -> str:
    """The ladder's tables: per family, per level, per dataset; then the budget rule."""
    points = doc["points"]
    lines = ["# Budget ladder", "",
             f"Normalized scores, IQM over seeds (pooled over datasets for a level or a "
             f"family) at {', '.join(f'{p:,}' for p in points)} updates; each ranking is "
             f"compared with the one at {points[-1]:,} (Kendall's tau-b; swaps: pairs in "
             "the other order).", ""]
    for kind, title in (("family", "Environment family"), ("level", "Quality level"),
                        ("dataset", "Dataset")):
        for name, group in doc[f"per_{kind}"].items():
            lines += [f"## {title}: {name}", "", f"datasets: {', '.join(group['datasets'])}",
                      "", "| variant | " + " | ".join(f"IQM at {p:,}" for p in points) + " |",
                      "| --- |" + " --- |" * len(points)]
            lines += [f"| {v} | " + " | ".join(_fmt(x) for x in vals) + " |"
                      for v, vals in group["iqm"].items()]
            lines.append("")
            for p in points[:-1]:
                tau, sw = group["tau"][str(p)], group["swaps"][str(p)]
                lines.append(f"- at {p:,}: {' > '.join(group['ranking'][str(p)])}; tau = "
                             f"{'n/a' if tau is None else f'{tau:.2f}'}; swaps: "
                             f"{', '.join(sw) or 'none'} ({len(sw)})")
            lines += [f"- at {points[-1]:,}: {' > '.join(group['ranking'][str(points[-1])])}",
                      ""]
    rule = doc.get("rule")
    if rule:
        lines += _rule_lines(rule)
    return "\n".join(lines)


def _rule_lines(rule: dict) -> list[str]:
    cap = rule["cap_s"]
    lines = ["## The budget rule", "",
             f"Per family, the smallest budget whose ranking agrees with the last (tau >= "
             f"{rule['threshold']}), under a cap of "
             f"{'none' if cap is None else f'{cap / 3600:.1f} h'} on the full regeneration "
             "by the sweep's own estimate.", "",
             "| family | budget |", "| --- | --- |"]
    lines += [f"| {f} | {b:,} |" for f, b in rule["budgets"].items()]
    lines += ["", f"- {rule['rule']}; estimated regeneration: "
              f"{rule['estimated_wall_s'] / 3600:.1f} h"
              + ("" if rule["within_cap"] else " (over the cap)"),
              "- budget-dependent (ranking not settled at the chosen budget): "
              + (", ".join(rule["budget_dependent"]) or "none"), ""]
    return lines


def sensitivity_markdown(table: dict, budget: int, datasets: Sequence[str]) -> str:
    """The sensitivity table: per algorithm and option, each value's mean and IQM."""
    lines = ["# Hyperparameter sensitivity", "",
             f"{budget:,} updates; tuning datasets: {', '.join(datasets)}. Selection rule: "
             "the best mean normalized score over every tuning dataset and seed (a tie "
             "keeps the default).", "",
             "| algorithm | option | value | mean | IQM | selected |",
             "| --- | --- | --- | --- | --- | --- |"]
    for algo, options in table.items():
        for opt, res in options.items():
            for r in res["rows"]:
                mark = "**selected**" if r["value"] == res["selected"] else ""
                if r["value"] == res["default"]:
                    mark = (mark + " (default)").strip()
                lines.append(f"| {algo} | {opt} | {r['value']} | {r['mean']:.1f} | "
                             f"{r['iqm']:.1f} | {mark} |")
    lines += ["", "Spread (best minus worst mean) per option: " + ", ".join(
        f"{a}.{o} {res['spread']:.1f}" for a, opts in table.items()
        for o, res in opts.items()), ""]
    return "\n".join(lines)
