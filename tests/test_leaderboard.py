"""The leaderboard builder on synthetic run directories with known scores."""

from __future__ import annotations

import csv
import io
import json
import threading

import numpy as np
import pytest
from matplotlib import image as mpimg
from typer.testing import CliRunner

from offbench.cli import app
from offbench.errors import OffbenchError
from offbench.report import scan_runs
from offbench.report.leaderboard import build_leaderboards, slug
from tests._report_fixtures import DS, DS2, EXPECTED_SHA, SHA_B, make_board, make_run

runner = CliRunner()


@pytest.fixture
def board(tmp_path):
    runs = tmp_path / "runs"
    finals = make_board(runs)
    return runs, tmp_path / "leaderboards", finals


def _doc(out, dataset_id=DS):
    return json.loads((out / f"{slug(dataset_id)}.json").read_text())


def test_scan_excludes_incomplete_and_other_dataset_version(board):
    runs, _, _ = board
    index = scan_runs(runs, expected_sha=EXPECTED_SHA)
    assert len(index.runs) == 12
    reasons = {e.path: e.reason for e in index.excluded}
    assert set(reasons) == {"test__synth__cart-v0/dql/seed5", "test__synth__cart-v0/diql/seed7"}
    assert "incomplete" in reasons["test__synth__cart-v0/dql/seed5"]
    assert "sha256" in reasons["test__synth__cart-v0/diql/seed7"]
    assert [r.seed for r in index.select(DS, "diql")] == [0, 1, 2, 3, 4]


def test_table_values_are_the_hand_computed_statistics(board):
    runs, out, finals = board
    result = build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False)
    assert result["included"] == 12 and len(result["excluded"]) == 2
    doc = _doc(out)
    rows = {r["algo"]: r for r in doc["rows"]}
    assert [r["algo"] for r in doc["rows"]] == ["diql", "dql"]  # ranked by IQM
    dql, diql = rows["dql"]["final"], rows["diql"]["final"]
    assert dql["per_seed"] == finals["dql"] == [10.0, 20.0, 30.0, 40.0, 50.0]
    assert dql["mean"] == 30.0 and dql["std"] == pytest.approx(np.std(finals["dql"], ddof=1),
                                                               abs=1e-4)
    assert dql["iqm"] == pytest.approx(0.3 * 20 + 0.4 * 30 + 0.3 * 40)
    # the outlier seed (95) barely moves the IQM: 0.3 * 35 + 0.4 * 45 + 0.3 * 55
    assert diql["iqm"] == pytest.approx(45.0) and diql["mean"] == pytest.approx(51.0)
    assert diql["iqm_ci"][0] <= diql["iqm"] <= diql["iqm_ci"][1]
    assert rows["diql"]["n_seeds"] == 5  # the seed on the other dataset version is not in
    assert rows["dql"]["final_return"]["mean"] == 60.0  # normalized = return / 2
    assert rows["dql"]["num_updates"] == [300] and rows["dql"]["seed_updates_per_s"] == 1000.0
    assert rows["dql"]["configs"] == "../runs/test__synth__cart-v0/dql"
    assert doc["dataset"]["sha256"] == EXPECTED_SHA[DS]
    assert doc["protocol"]["eval_every"] == [100] and doc["protocol"]["eval_episodes"] == [2]
    assert {e["path"] for e in doc["excluded"]} == {"test__synth__cart-v0/dql/seed5",
                                                    "test__synth__cart-v0/diql/seed7"}
    # a dataset without reference scores is scored by raw return, and says so
    doc2 = _doc(out, DS2)
    assert doc2["score"] == "return" and doc2["rows"][0]["final"]["per_seed"] == [-20.0, -10.0]


def test_markdown_csv_and_readme(board):
    runs, out, _ = board
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False)
    md = (out / f"{slug(DS)}.md").read_text()
    assert f"`{EXPECTED_SHA[DS]}`" in md
    assert "synthetic random" in md and "synthetic expert" in md  # reference sources
    assert "300 updates, evaluation every 100 updates with 2 greedy episodes" in md
    assert "commit: c0ffee" in md and "offbench version: 0.1.0" in md
    assert "| dql | 30.0 ± 15.8 | 30.0 [" in md
    assert "`test__synth__cart-v0/dql/seed5`: incomplete" in md
    assert "`test__synth__cart-v0/diql/seed7`: dataset sha256" in md
    assert "[runs](../runs/test__synth__cart-v0/dql/)" in md
    rows = list(csv.DictReader(io.StringIO((out / f"{slug(DS)}.csv").read_text())))
    assert [(r["algo"], float(r["final_iqm"])) for r in rows] == [("diql", 45.0), ("dql", 30.0)]
    assert rows[1]["seeds"] == "0 1 2 3 4"
    readme = (out / "README.md").read_text()
    assert f"[{DS}]({slug(DS)}.md)" in readme and f"[{DS2}]({slug(DS2)}.md)" in readme
    assert "| diql | 45.0 [" in readme and "(1/1 datasets)" in readme
    assert "offbench sweep --protocol leaderboards/protocol.toml" in readme
    assert "diql/seed7" in readme  # excluded runs are listed in the summary too


def test_rebuild_is_byte_identical_and_leaves_no_temp_files(board):
    runs, out, _ = board
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA)
    first = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA)
    second = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert first == second
    assert {f"{slug(DS)}.{e}" for e in ("md", "csv", "json", "png")} <= set(first)
    assert not [n for n in first if n.endswith(".tmp")]


def test_curve_png_is_non_trivial(board):
    runs, out, _ = board
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA)
    png = out / f"{slug(DS)}.png"
    assert png.stat().st_size > 20_000
    img = mpimg.imread(png)
    assert img.shape[0] >= 300 and img.shape[1] >= 800  # two panels: return, normalized
    assert img[..., :3].std() > 0.05  # not a blank canvas
    # a dataset without reference scores gets one panel
    assert mpimg.imread(out / f"{slug(DS2)}.png").shape[1] < img.shape[1]


def test_without_a_reference_sha_the_majority_decides_and_it_is_said(board):
    runs, out, _ = board
    index = scan_runs(runs)  # no catalog entry, nothing installed: unverified
    assert any("differs" in e.reason for e in index.excluded)
    assert "not verified" in index.datasets_info[DS].sha_source


def test_installed_dataset_sha_is_the_reference(tmp_path):
    from offbench.data import store
    from tests._data_fixtures import write_hand_built

    did = write_hand_built("test/hand/built-v0", ref_min_source="measured")
    sha = store.read_manifest(store.dataset_dir(did))["files"]["data.h5"]["sha256"]
    runs = tmp_path / "runs"
    make_run(runs, "dql", 0, [1.0, 2.0], dataset_id=did, sha=sha)
    make_run(runs, "dql", 1, [1.0, 3.0], dataset_id=did, sha=SHA_B)
    index = scan_runs(runs)
    assert [r.seed for r in index.runs] == [0]
    assert index.datasets_info[did].sha_source == "installed dataset"
    assert [e.seed for e in index.excluded] == [1]


def test_updating_one_dataset_keeps_the_summary_whole(board):
    runs, out, _ = board
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False)
    make_run(runs, "cql", 0, [0.0, 10.0, 20.0])  # the same 300-update protocol
    build_leaderboards(runs, out, datasets=[DS], expected_sha=EXPECTED_SHA, curves=False)
    readme = (out / "README.md").read_text()
    assert "| cql |" in readme and DS2 in readme


def test_concurrent_builds_serialize(board):
    runs, out, _ = board
    errors = []

    def build():
        try:
            build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False)
        except Exception as exc:  # noqa: BLE001 - surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=build) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert _doc(out)["rows"][0]["algo"] == "diql"
    assert not list(out.glob(".*.tmp"))


def test_cli_build_and_errors(board, tmp_path):
    runs, out, _ = board
    res = runner.invoke(app, ["leaderboard", "build", "--runs", str(runs), "--out", str(out),
                              "--no-curves"])
    # the board holds an unfinished run and one on other data: listed, and exit 1
    assert res.exit_code == 1, res.output
    assert "excluded" in res.output and "dql/seed5" in res.output
    assert "2 run(s) excluded" in res.stderr and "README.md" in res.stderr
    assert (out / "README.md").exists()
    res = runner.invoke(app, ["leaderboard", "build", "--runs", str(runs), "--out", str(out),
                              "--no-curves", "--json"])
    assert res.exit_code == 1 and json.loads(res.stdout)["included"] == 12
    res = runner.invoke(app, ["leaderboard", "build", "--runs", str(tmp_path / "nope")])
    assert res.exit_code == 2 and "no runs folder" in res.output
    res = runner.invoke(app, ["leaderboard", "build", "--runs", str(runs), "--window", "0"])
    assert res.exit_code == 2 and "--window" in res.output
    with pytest.raises(OffbenchError):
        scan_runs(tmp_path / "missing")


# The regeneration end to end (one `offbench sweep`, then a byte-identical rebuild) is
# tests/test_sweep.py::test_sweep_builds_tables_that_leaderboard_build_reproduces.


def test_catalog_sha_and_reference_sources_are_used(board, monkeypatch):
    runs, out, _ = board
    entry = {"files": {"data.h5": {"sha256": EXPECTED_SHA[DS], "size": 1},
                       "manifest.json": {"sha256": "m" * 64, "size": 1}},
             "env_id": "CartPole-v1", "ref_min_score": 0.0, "ref_max_score": 200.0,
             "ref_min_source": "catalog: random policy", "ref_max_source": "catalog: expert",
             "metadata": {}}
    monkeypatch.setattr("offbench.report.runs_index.catalog_entries", lambda: {DS: entry})
    build_leaderboards(runs, out, curves=False)
    doc = _doc(out)
    assert doc["dataset"]["sha_source"] == "catalog"
    assert doc["dataset"]["ref_min_source"] == "catalog: random policy"
    assert sorted(e["seed"] for e in doc["excluded"]) == [5, 7]


def test_table_stems_keep_every_dot_and_follow_run_path(tmp_path):
    from offbench.report.leaderboard import table_file
    from offbench.report.runs_index import algo_folder, dataset_folder, dataset_id_from_folder
    from offbench.runs import run_path

    for did in ("lab/cp-1.5m-v0", "lab/cp-1.9m-v0", "a/b/c.d-v12", DS):
        d = run_path(tmp_path, did, "pkg.mod:Agent", 3)
        assert d.relative_to(tmp_path).parts == (dataset_folder(did), algo_folder("pkg.mod:Agent"),
                                                 "seed3")
        assert table_file(tmp_path, did, "md") == tmp_path / f"{dataset_folder(did)}.md"
        assert dataset_id_from_folder(dataset_folder(did)) == did
    assert table_file(tmp_path, "lab/cp-1.5m-v0", "json").name == "lab__cp-1.5m-v0.json"


def test_curves_end_at_the_final_score_the_table_reports(tmp_path, monkeypatch):
    """3 evaluations under a 5-point window: the line's last point is the table's mean
    final score (a trailing average ended at half of it), and the figure says how."""
    from offbench.report import curves

    runs = tmp_path / "runs"
    for seed, final in enumerate([140.0, 144.0, 148.0]):
        make_run(runs, "dql", seed, [0.0, final / 2, final])
    result = build_leaderboards(runs, tmp_path / "lb", expected_sha=EXPECTED_SHA, curves=False)
    doc = _doc(tmp_path / "lb")
    index = scan_runs(runs, expected_sha=EXPECTED_SHA)
    updates, smooth, raw = curves.seed_curves(index.select(DS, "dql"), "normalized", 5)
    assert list(updates) == [100, 200, 300]
    assert smooth.mean(axis=0)[-1] == pytest.approx(doc["rows"][0]["final"]["mean"]) == 72.0
    assert raw[:, -1].tolist() == [70.0, 72.0, 74.0]
    titles = []
    real = curves.figure_png
    monkeypatch.setattr(curves, "figure_png",
                        lambda fig: titles.append(fig._suptitle.get_text()) or real(fig))
    curves.plot_dataset(index, DS, window=5)
    title = " ".join(titles[0].split())
    assert "centred moving average over 5 evaluations" in title
    assert "shrinking at both ends" in title and "dots: raw mean" in title
    md = (tmp_path / "lb" / f"{slug(DS)}.md").read_text()
    assert "centred moving average over 5 evaluations whose window shrinks at both ends" in md
    assert "the last point is the final score" in md and "dots: the raw" in md
    assert result["written"]


def test_throughput_is_seed_updates_per_s_over_the_rows_training_time(tmp_path):
    """Seeds 0-2 in one 3-seed stack at 100 model updates/s (3 s for 300 updates), seeds
    3-4 in a 2-seed stack at 200 (1.5 s): 1500 seed-updates in 4.5 s = 333.3, not the
    per-model mean (140) the column used to show as updates/s."""
    runs = tmp_path / "runs"
    for seed in range(5):
        rate, stack = (100.0, 3) if seed < 3 else (200.0, 2)
        make_run(runs, "dql", seed, [1.0, 2.0, 3.0], updates_per_s=rate, stacked_seeds=stack)
    for seed in range(2):  # summaries that do not say how many seeds trained together
        make_run(runs, "cql", seed, [1.0, 2.0, 3.0], updates_per_s=500.0, stacked_seeds=None)
    out = tmp_path / "lb"
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False)
    rows = {r["algo"]: r for r in _doc(out)["rows"]}
    assert rows["dql"]["seed_updates_per_s"] == pytest.approx(1500 / 4.5, abs=0.05)
    assert rows["cql"]["seed_updates_per_s"] is None  # unknown, not a per-model figure
    md = (out / f"{slug(DS)}.md").read_text()
    assert "| seed-updates/s | configs |" in md and "| updates/s |" not in md
    assert "| 333 |" in md and "| n/a | [runs]" in md
    assert "seed-updates/s = gradient updates summed over the row's seeds, per second of " \
           "training time" in md
    header = (out / f"{slug(DS)}.csv").read_text().splitlines()[0].split(",")
    assert "seed_updates_per_s" in header and "updates_per_s" not in header


def _level_doc(dataset_id, score="normalized", **per_seed):
    return {"dataset": {"dataset_id": dataset_id}, "score": score,
            "rows": [{"algo": a, "final": {"per_seed": v}} for a, v in per_seed.items()]}


def test_aggregate_per_quality_level_pools_that_levels_datasets():
    from offbench.report.leaderboard import level_aggregates, level_section

    docs = [_level_doc("ns/grid/partial-v1", dql=[5.0, 5.0]),
            _level_doc("ns/b/medium-v0", dql=[1.0, 2.0, 3.0, 4.0]),
            _level_doc("ns/a/random-v0", dql=[0.0, 10.0, 20.0, 30.0], bc=[7.0, 7.0]),
            _level_doc("ns/c/random-v0", dql=[40.0, 50.0, 60.0, 70.0]),
            _level_doc("ns/d/expert-v0", "return", dql=[300.0, 400.0])]  # raw return: not pooled
    levels = level_aggregates(docs, reps=200, seed=0)
    assert list(levels) == ["random", "medium"]  # standard levels, in order; not 'partial'
    # eight pooled seeds: the middle four are 20, 30, 40, 50
    assert levels["random"]["dql"]["iqm"] == pytest.approx(35.0)
    assert levels["random"]["dql"]["datasets"] == 2 and levels["random"]["dql"]["runs"] == 8
    assert levels["random"]["bc"]["datasets"] == 1
    assert levels["medium"]["dql"]["iqm"] == pytest.approx(2.5)
    lo, hi = levels["random"]["dql"]["iqm_ci"]
    assert 0.0 <= lo <= 35.0 <= hi <= 70.0
    lines = level_section(docs, ["dql", "bc"], reps=200, seed=0)
    assert lines[2] == "| algorithm | random (2 datasets) | medium (1 dataset) |"
    assert lines[4].startswith("| dql | 35.0 [") and lines[5].endswith("] | - |")
    assert level_section([docs[-1]], ["dql"], reps=200, seed=0) == []
    # the site's front page shows the same table
    from offbench.report.site.index_page import levels_section

    html = levels_section(docs, reps=200, seed=0)
    assert '<table id="levels"' in html and "random: 2, medium: 1" in html
    assert '<td data-sort="35.0">35.0 [' in html
    assert levels_section([docs[-1]], reps=200, seed=0) == ""
