"""Dataset measures (offbench.data.measures): TQ and SACo on hand-made datasets whose
answers are known, the reference rule, and every standard dataset's measures in
`datasets info` and against what the catalog already says."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from offbench.data import catalog, measures
from offbench.data.dataset import Dataset
from tests._cli import run


def make(obs, actions, episodes, refs=(0.0, 10.0), time_limit=3, did="t/hand/made-v0"):
    """A dataset from observations, actions and per-episode (rewards, how it ends), the
    end being "term", "limit" (truncated at the time limit) or "cut" (truncated early)."""
    obs = np.asarray(obs)
    rewards, terms, truncs, starts = [], [], [], []
    for ep_rewards, end in episodes:
        starts.append(len(rewards))
        rewards += list(ep_rewards)
        terms += [False] * (len(ep_rewards) - 1) + [end == "term"]
        truncs += [False] * (len(ep_rewards) - 1) + [end != "term"]
    n = len(rewards)
    assert obs.shape[0] == n and len(actions) == n
    space = (gym.spaces.Box(-100.0, 100.0, obs.shape[1:], np.float32) if obs.dtype.kind == "f"
             else gym.spaces.Box(0, 255, obs.shape[1:], np.uint8))
    meta = {"env_id": "CartPole-v1", "env_spec": json.dumps({"max_episode_steps": time_limit})}
    if refs is not None:
        meta.update(ref_min_score=refs[0], ref_max_score=refs[1])
    return Dataset(did, obs, np.asarray(actions, dtype=np.int64),
                   np.asarray(rewards, dtype=np.float32), obs.copy(), np.asarray(terms),
                   np.asarray(truncs), np.asarray(starts, dtype=np.int64), space,
                   gym.spaces.Discrete(3), meta)


def test_tq_is_the_mean_complete_return_between_the_references():
    # returns 2 (terminated) and 4 (time limit); the budget-cut 50 is no policy's return
    episodes = [([1, 1], "term"), ([1, 1, 2], "limit"), ([50], "cut")]
    ds = make(np.zeros((6, 2), np.float32), [0] * 6, episodes, refs=(0.0, 10.0))
    assert measures.trajectory_quality(ds) == pytest.approx(0.3)
    assert measures.trajectory_quality(make(ds.observations, [0] * 6, episodes,
                                            refs=(-2.0, 4.0))) == pytest.approx(5 / 6)
    assert measures.trajectory_quality(make(ds.observations, [0] * 6, episodes,
                                            refs=None)) is None


def test_tq_is_undefined_for_one_step_samples():
    ds = make(np.zeros((4, 2), np.float32), [0] * 4,
              [([-1], "cut"), ([-1], "cut"), ([-1], "cut"), ([5], "term")])
    assert measures.trajectory_quality(ds) is None
    assert "3 of 4 episodes end before termination" in measures.tq_undefined(ds)


def test_saco_counts_exact_pairs_of_discrete_observations():
    img = np.array([[0, 1], [0, 1], [1, 0], [0, 1]], np.uint8)
    ds = make(img, [0, 0, 0, 1], [([0, 0, 0, 0], "term")], time_limit=9)
    # (01, a0), (10, a0), (01, a1): three pairs; the reference holds six
    ref = make(np.array([[0, 1], [1, 0], [1, 1]] * 2, np.uint8), [0, 0, 0, 1, 1, 1],
               [([0] * 6, "term")], time_limit=9)
    counting = measures.counting_for(ref)
    assert counting.exact
    assert measures.unique_pairs(ds, counting) == 3 and measures.unique_pairs(ref, counting) == 6
    assert measures.state_action_coverage(ds, ref) == 0.5
    # a finite float code (one-hot) is counted exactly too, -0.0 the same state as 0.0
    onehot = make(np.array([[0.0, 1.0], [-0.0, 1.0], [1.0, 0.0]], np.float32), [2, 2, 2],
                  [([0, 0, 0], "term")])
    assert measures.counting_for(onehot).exact
    assert measures.unique_pairs(onehot, measures.counting_for(onehot)) == 2


def test_saco_bins_continuous_states_over_the_reference_range():
    # 100 bin centres plus both ends of [0, 10]: 102 values, so binned, 100 bins of 0.1
    xs = np.concatenate([(np.arange(100) + 0.5) / 10, [0.0, 10.0]]).astype(np.float32)
    ref = make(xs[:, None], [0] * 102, [([0] * 102, "term")], time_limit=200)
    counting = measures.counting_for(ref)
    assert not counting.exact and (counting.low[0], counting.high[0]) == (0.0, 10.0)
    assert measures.unique_pairs(ref, counting) == 100
    # bins 0, 0, 1, 99 (20 is past the range), 0 (below it), 99; action 1 is a new pair
    ds = make(np.array([[0.01], [0.02], [0.15], [20.0], [-5.0], [9.99], [0.01]], np.float32),
              [0, 0, 0, 0, 0, 0, 1], [([0] * 7, "term")], time_limit=9)
    assert measures.unique_pairs(ds, counting) == 4
    assert measures.state_action_coverage(ds, ref) == 0.04
    fields = measures.measure(ds, ref, "t/ref-v0")
    assert (fields["saco"], fields["measures"]["unique_pairs"]) == (0.04, 4)
    assert fields["measures"]["counting"].startswith("binned: 100 equal-width bins")


def test_the_reference_is_the_dqlrnd_dataset_else_the_full_coverage_one():
    entries = {
        "a/random-v0": {"env_id": "E-v0", "metadata": {"policy": "random"}},
        "a/dqlrnd-v0": {"env_id": "E-v0", "metadata": {"policy": "dqlrnd"}},
        "g/old-v0": {"env_id": "G-v0", "coverage": 1.0, "superseded_by": "g/full-v1"},
        "g/part-v1": {"env_id": "G-v0", "coverage": 0.6},
        "g/full-v1": {"env_id": "G-v0", "coverage": 1.0},
    }
    assert measures.reference_id("E-v0", entries) == "a/dqlrnd-v0"
    assert measures.reference_id("G-v0", entries) == "g/full-v1"
    assert measures.reference_id("Other-v0", entries) is None


def test_every_standard_dataset_has_tq_and_saco_in_datasets_info():
    entries = catalog.load_catalog()
    for did, entry in sorted(entries.items()):
        r = run("datasets", "info", did, "--json")
        assert r.exit_code == 0, r.output
        info = json.loads(r.output)
        assert "tq" in info and isinstance(info["saco"], float), did
        detail = info["measures"]
        if did == detail["saco_reference"]:
            assert info["saco"] == 1.0
        if "support_optimal_return" in entry:  # the grid world: SACo is its coverage
            assert detail["unique_pairs"] == entry["pairs_in_dataset"]
            assert detail["reference_unique_pairs"] == entry["valid_pairs"]
        if info["tq"] is None:
            assert entry["metadata"]["policy"] in ("gridworld-uniform", "gridworld-coverage")
        else:  # the build script's normalized mean return, computed apart
            assert info["tq"] == pytest.approx(entry["normalized_mean_return"] / 100, abs=1e-4)


@pytest.mark.slow
def test_the_recorded_command_adds_the_measures_and_changes_nothing_else(tmp_path):
    """`python scripts/build_catalog.py --measure`, on a copy of datasets/: the catalog
    gains tq, saco and measures (the data layer's own numbers), nothing else moves."""
    import shutil
    import subprocess
    import sys

    root = catalog.bundled_mirror()
    out = tmp_path / "datasets"
    shutil.copytree(root, out)
    proc = subprocess.run([sys.executable, str(root.parent / "scripts" / "build_catalog.py"),
                           "--measure", "--out", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    before = json.loads((root / "catalog.json").read_text())["datasets"]
    after = json.loads((out / "catalog.json").read_text())["datasets"]
    assert sorted(after) == sorted(before)
    for did, entry in after.items():
        assert {k: v for k, v in entry.items() if k not in measures.FIELDS} == {
            k: v for k, v in before[did].items() if k not in measures.FIELDS}, did
        assert {k: entry[k] for k in measures.FIELDS} == measures.standard_fields(
            did, {k: v for k, v in before[did].items() if k not in measures.FIELDS}), did
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    changed = [p for p in files if (out / p).read_bytes() != (root / p).read_bytes()]
    assert set(changed) <= {Path("catalog.json"), Path("README.md")}
    assert "| offbench/cartpole/dqlrnd-v0 | 0.120 | 1.000 |" in (out / "README.md").read_text()


def test_the_figure_puts_every_algorithm_on_every_committed_board():
    from offbench.report import measures_plot
    from offbench.report.leaderboard import read_docs
    from offbench.report.site import index_page

    docs = read_docs(catalog.bundled_mirror().parent / "leaderboards")
    entries = catalog.load_catalog()
    pts = measures_plot.points(docs, entries)
    scores = {(d["dataset"]["dataset_id"], r["algo"]): r["final"]["iqm"]
              for d in docs for r in d["rows"]}
    assert {(p.dataset_id, p.algo) for p in pts} == set(scores) and len(pts) >= 27 * 5
    for p in pts:
        fields = measures.standard_fields(p.dataset_id, entries[p.dataset_id])
        assert (p.score, p.tq, p.saco) == (scores[p.dataset_id, p.algo], fields["tq"],
                                           fields["saco"])
    png = measures_plot.draw_png(pts)
    assert png.startswith(b"\x89PNG") and png == measures_plot.draw_png(pts)
    fig = measures_plot.plotly_figure(pts)
    assert [t["name"] for t in fig["data"]] == ["bc", "cql", "diql", "dql", "iql"]
    bc = fig["data"][0]
    na = {d for d, y in zip(bc["text"], bc["y"], strict=True) if y == measures_plot.NA_TQ}
    one_step = {d for d, e in entries.items()
                if e["metadata"]["policy"] in ("gridworld-uniform", "gridworld-coverage")}
    assert na == one_step and len(one_step) == 5
    section = index_page.measures_section(docs, entries)
    assert section.count('id="measures"') == 1 and 'id="measures-plot"' in section
    # boards of datasets outside the catalog have no measures: no section, no dead link
    foreign = [{**d, "dataset": {**d["dataset"], "dataset_id": "t/x/y-v0"}} for d in docs[:2]]
    assert index_page.measures_section(foreign, entries) == ""


def test_a_dataset_of_a_standard_env_is_measured_against_its_reference():
    """A user's CartPole data: TQ from its own references, SACo against the standard
    dqlrnd dataset's bins; an observation shape the reference lacks gets no SACo."""
    obs = np.zeros((3, 4), np.float32)
    ds = make(obs, [0, 1, 1], [([1, 1, 1], "term")], refs=(1.0, 4.0))
    fields = measures.dataset_fields(ds)
    assert fields["tq"] == round(2 / 3, 4)  # rounded as the catalog records it
    ref = fields["measures"]["reference_unique_pairs"]
    assert fields["measures"]["saco_reference"] == "offbench/cartpole/dqlrnd-v0"
    assert (fields["measures"]["unique_pairs"], fields["saco"]) == (2, round(2 / ref, 4))
    other = measures.dataset_fields(make(np.zeros((3, 2), np.float32), [0, 1, 1],
                                         [([1, 1, 1], "term")]))
    assert other["saco"] is None and "shape (4,)" in other["measures"]["saco_note"]


def test_info_of_installed_datasets_has_the_measures():
    """A downloaded standard dataset shows the catalog's measures; a collected one is
    measured on the spot, against the standard reference of its environment."""
    import offbench
    from tests._data_fixtures import collect_random

    did = "offbench/gridworld/narrow-v1"
    offbench.load_dataset(did, download=True)
    info = json.loads(run("datasets", "info", did, "--json").output)
    assert info["installed"] is True
    expected = measures.standard_fields(did, catalog.load_catalog()[did])
    assert {k: info[k] for k in measures.FIELDS} == expected and expected["saco"] == 0.2955
    mine = collect_random("t/cp/random-v0", steps=300, seed=3)
    info = json.loads(run("datasets", "info", mine, "--json").output)
    ds = offbench.load_dataset(mine)
    assert info["tq"] == round(measures.trajectory_quality(ds), 4)
    assert info["measures"]["saco_reference"] == "offbench/cartpole/dqlrnd-v0"
    assert 0 < info["saco"] < 300 / 71158
    r = run("datasets", "info", mine)
    text = " ".join(r.output.replace("│", " ").split())
    assert r.exit_code == 0 and "pairs / 71158 in offbench/cartpole/dqlrnd-v0" in text
