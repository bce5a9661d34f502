"""The leaderboard's offline-selected rows and the site's OPE section, from hand-made
``offbench ope`` results beside the runs; and nothing of either without them."""

from __future__ import annotations

import html
import json
from pathlib import Path

import pytest

from offbench.errors import InvalidInputError
from offbench.ope.driver import KIND
from offbench.report.leaderboard import build_leaderboards, slug
from offbench.report.offline import ope_folder
from offbench.report.site import build_site
from tests._report_fixtures import DS, DS2, EXPECTED_SHA, SHA_A, make_board

REPS = 200
INJECTED = '<img src=x onerror="alert(1)">'
# seed -> (fqe estimate, td error): dql's fqe ranks seed 2 first (final 30, best seed 4
# scores 50), diql's seed 4 (95, the best); td (lower is better) picks dql seed 1.
DQL = {0: (5.0, 0.9), 1: (6.0, 0.1), 2: (9.0, 0.5), 3: (7.0, 0.4), 4: (8.0, 0.3)}
DIQL = {0: (1.0, 0.2), 1: (2.0, 0.2), 2: (3.0, 0.2), 3: (4.0, 0.2), 4: (30.0, 0.2)}
FINALS = {"dql": [10.0, 20.0, 30.0, 40.0, 50.0], "diql": [25.0, 35.0, 45.0, 55.0, 95.0]}


def _entry(name: str, value: float, higher: bool, norm: float | None) -> dict:
    return {"estimator": name, "value": value, "normalized": norm, "details": {},
            "higher_is_better": higher, "estimates_value": norm is not None}


def write_ope(runs: Path, sha: str = SHA_A, extra: str | None = None) -> Path:
    per_run = []
    for algo, table in (("dql", DQL), ("diql", DIQL)):
        for seed, (fqe, td) in table.items():
            est = {"fqe": _entry("fqe", fqe, True, fqe * 10), "td": _entry("td", td, False, None)}
            if extra:
                est[extra] = _entry(extra, fqe, True, None)
            per_run.append({"run": f"{slug(DS)}/{algo}/seed{seed}", "algo": algo, "seed": seed,
                            "online": {"normalized": FINALS[algo][seed]}, "estimates": est})
    metrics = {"fqe": {"policies": 10, "abs_error": 12.5, "spearman": 0.61,
                       "regret_at_1": 0.0},
               "td": {"policies": 10, "abs_error": None, "spearman": -0.2,
                      "regret_at_1": 75.0}}
    doc = {"kind": KIND, "dataset": {"id": DS, "sha256": sha}, "grid_world": False,
           "runs": [r["run"] for r in per_run], "metrics": metrics, "per_run": per_run}
    folder = ope_folder(runs, DS)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ope.json").write_text(json.dumps(doc))
    return folder / "ope.json"


def _build(runs: Path, out: Path) -> dict[str, bytes]:
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False, reps=REPS)
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}


def test_offline_selected_beside_oracle_only_with_ope_results(tmp_path):
    runs = tmp_path / "runs"
    make_board(runs)
    before = _build(runs, tmp_path / "a")
    assert b"offline" not in before[f"{slug(DS)}.json"].lower()
    assert b"Offline selection" not in before[f"{slug(DS)}.md"]
    write_ope(runs)
    after = _build(runs, tmp_path / "b")
    doc = json.loads(after[f"{slug(DS)}.json"])
    rows = {r["algo"]: r for r in doc["rows"]}
    assert rows["dql"]["offline_selected"] == {
        "estimator": "fqe", "seed": 2, "score": 30.0, "oracle_seed": 4, "oracle": 50.0,
        "regret": 20.0, "seeds_scored": 5}
    assert rows["diql"]["offline_selected"]["seed"] == 4
    assert rows["diql"]["offline_selected"]["regret"] == 0.0
    assert doc["ope"]["metrics"]["fqe"]["spearman"] == 0.61
    fqe = doc["ope"]["points"]["fqe"]  # (algo, seed) order: diql first
    assert [p["estimate"] for p in fqe[:5]] == [10.0, 20.0, 30.0, 40.0, 300.0]
    md = after[f"{slug(DS)}.md"].decode()
    assert "| dql | 30.0 (2) | 50.0 (4) | 20.0 | 5/5 |" in md
    assert "| fqe | 10 | 12.5 | 0.61 | 0.0 |" in md
    # the other dataset and the README are untouched; the CSV too
    for name in (f"{slug(DS2)}.md", f"{slug(DS2)}.json", f"{slug(DS)}.csv"):
        assert after[name] == before[name], name
    assert after[f"{slug(DS)}.md"].startswith(before[f"{slug(DS)}.md"].split(b"![")[0])


def test_a_lower_is_better_estimator_picks_the_lowest(tmp_path):
    from offbench.report.offline import _estimates, read_ope, select_row

    runs = tmp_path / "runs"
    write_ope(runs)
    row = {"algo": "dql", "seeds": [0, 1, 2, 3, 4], "final": {"per_seed": FINALS["dql"]}}
    picked = select_row(row, _estimates(read_ope(runs, DS, SHA_A), "td"), "td")
    assert (picked["seed"], picked["score"], picked["regret"]) == (1, 20.0, 30.0)
    row["seeds"], row["final"]["per_seed"] = [0, 1], FINALS["dql"][:2]  # 3 and 4 missing
    picked = select_row(row, _estimates(read_ope(runs, DS, SHA_A), "fqe"), "fqe")
    assert (picked["seed"], picked["oracle_seed"], picked["seeds_scored"]) == (1, 1, 2)


def test_ope_results_of_other_data_are_refused_in_one_line(tmp_path):
    runs = tmp_path / "runs"
    make_board(runs)
    path = write_ope(runs, sha="c" * 64)
    with pytest.raises(InvalidInputError, match="the results of other data") as err:
        build_leaderboards(runs, tmp_path / "lb", expected_sha=EXPECTED_SHA, curves=False,
                           reps=REPS)
    assert "\n" not in str(err.value) and str(path) in str(err.value)
    path.write_text("{not json")
    with pytest.raises(InvalidInputError, match="not readable JSON"):
        build_leaderboards(runs, tmp_path / "lb2", expected_sha=EXPECTED_SHA, curves=False,
                           reps=REPS)


def test_site_ope_section_shows_the_scatter_and_metrics_escaped(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "lb"
    make_board(runs)
    _build(runs, out)
    site = Path(build_site(runs, out, expected_sha=EXPECTED_SHA, reps=REPS, cards=[])["site"])
    plain = (site / "datasets" / f"{slug(DS)}.html").read_text()
    assert 'id="ope"' not in plain and "ope-fqe" not in plain
    write_ope(runs, extra=INJECTED)
    _build(runs, out)
    site = Path(build_site(runs, out, expected_sha=EXPECTED_SHA, reps=REPS, cards=[])["site"])
    page = (site / "datasets" / f"{slug(DS)}.html").read_text()
    assert '<h2 id="ope">Offline policy evaluation</h2>' in page
    data = page.split('id="ope-fqe-data">', 1)[1].split("</script>", 1)[0]
    fig = json.loads(data)
    dql = next(t for t in fig["data"] if t["name"] == "DQL" or t["name"].lower() == "dql")
    assert dql["x"] == [50.0, 60.0, 90.0, 70.0, 80.0] and dql["y"] == FINALS["dql"]
    assert any(t["name"] == "estimate = online" for t in fig["data"])  # fqe: normalized
    assert 'data-estimator="fqe"' in page and "0.61" in page
    assert "30.0 (seed 2)" in page and "50.0 (seed 4)" in page
    assert INJECTED not in page and "<img" not in page
    assert html.escape(INJECTED, quote=True) in page or "\\u003cimg" in page
    other = (site / "datasets" / f"{slug(DS2)}.html").read_text()
    assert 'id="ope"' not in other
