"""Protocol v2's score mechanics: the last-3 mean and the best evaluation from hand-made
evaluations, the final evaluation apart from the curve, the CPU every run records, the
score rule of a leaderboard build and of a protocol file, and v1's runs and tables as
they were."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from offbench.agents import get_algo, make_config
from offbench.envs.evaluate import eval_seed
from offbench.errors import InvalidInputError
from offbench.report.leaderboard import build_leaderboards, slug
from offbench.runs import (
    RunFileError,
    best_of,
    check_run,
    final_eval_record,
    folder_files,
    last_mean,
    parse_cpuinfo,
    protocol_difference,
    read_jsonl,
    rule_score,
    run_path,
)
from offbench.train import train
from offbench.train.protocol import RunProtocol
from tests._agent_fixtures import cartpole_dataset
from tests._report_fixtures import DS, DS2, EXPECTED_SHA, make_run

EVALS = [{"update": 100 * (k + 1), "mean_return": r, "normalized": r / 2}
         for k, r in enumerate([10.0, 80.0, 20.0, 30.0, 70.0])]


def test_last3_and_best_of_hand_made_evaluations():
    assert last_mean(EVALS, "mean_return") == pytest.approx((20 + 30 + 70) / 3)
    assert last_mean(EVALS, "normalized") == pytest.approx((10 + 15 + 35) / 3)
    assert last_mean(EVALS[:2], "mean_return") == 45.0  # fewer than 3: all of them
    assert best_of(EVALS, "mean_return") == 80.0 and best_of(EVALS, "normalized") == 40.0
    assert rule_score(EVALS, "mean_return", "last") == 70.0
    assert rule_score(EVALS, "mean_return", "last3") == pytest.approx(40.0)
    no_ref = [{**e, "normalized": None} for e in EVALS]
    assert last_mean(no_ref, "normalized") is None and best_of(no_ref, "normalized") is None


def test_final_eval_record_has_its_standard_error_normalized_too():
    record = final_eval_record(500, [1.0, 2.0, 3.0, 6.0], 1_000_010, lambda r: 100 * r / 20)
    assert record["mean_return"] == 3.0 and record["episodes"] == 4
    se = float(np.std([1, 2, 3, 6], ddof=1)) / 2
    assert record["stderr"] == pytest.approx(se)
    assert record["normalized"] == 15.0 and record["normalized_stderr"] == pytest.approx(5 * se)
    one = final_eval_record(500, [4.0], 7, lambda r: None)
    assert one["stderr"] is None and one["normalized"] is None
    assert one["normalized_stderr"] is None


def test_cpu_model_and_vector_flags_from_cpuinfo_text():
    x86 = ("processor\t: 0\nmodel name\t: Some CPU @ 2GHz\nflags\t\t: fpu sse avx2 avx512f "
           "avx512_bf16 amx_tile amx_bf16\n\nprocessor\t: 1\nmodel name\t: Other\n")
    assert parse_cpuinfo(x86) == ("Some CPU @ 2GHz", ["avx2", "avx512f", "avx512_bf16",
                                                      "amx_tile", "amx_bf16"])
    assert parse_cpuinfo("processor\t: 0\nflags\t: fpu sse2\n") == (None, [])
    assert parse_cpuinfo("") == (None, None)  # says nothing: unknown, not "none"


# ---- a tiny run -------------------------------------------------------------------------

TINY = {"hidden": (16, 16), "batch_size": 32, "log_every": 50}


@pytest.fixture(scope="module")
def cartpole():
    return cartpole_dataset(steps=2000)


def _train(dataset, run_dir, **protocol):
    proto = RunProtocol(num_updates=150, eval_every=50, eval_episodes=2, log_every=50,
                        **protocol)
    config = make_config(get_algo("dql"), TINY)
    return train("dql", dataset, config, run_dir, proto, quiet=True)


def test_a_run_with_a_final_eval_writes_it_apart_and_its_curve_unchanged(cartpole, tmp_path):
    v1, v2 = (run_path(tmp_path / name, cartpole.id, "dql", 0) for name in ("v1", "v2"))
    plain = _train(cartpole, v1)
    final = _train(cartpole, v2, final_eval_episodes=6)
    assert (v1 / "evals.jsonl").read_bytes() == (v2 / "evals.jsonl").read_bytes()  # same curve
    assert "final_eval" not in plain
    record = final["final_eval"]
    assert record["episodes"] == 6 and len(record["returns"]) == 6
    assert record["update"] == 150 and record["first_env_seed"] == eval_seed(0) + 2
    assert record["mean_return"] == pytest.approx(np.mean(record["returns"]))
    assert record["stderr"] == pytest.approx(np.std(record["returns"], ddof=1) / math.sqrt(6))
    evals = read_jsonl(v2 / "evals.jsonl")
    assert [e["update"] for e in evals] == [50, 100, 150]
    assert final["final_last3_return"] == pytest.approx(np.mean([e["mean_return"] for e in evals]))
    assert final["final_last3_updates"] == [50, 100, 150]
    v1_config = json.loads((v1 / "config.json").read_text())
    v2_config = json.loads((v2 / "config.json").read_text())
    assert "final_eval_episodes" not in v1_config["protocol"]  # v1's record, as it was
    assert v2_config["protocol"]["final_eval_episodes"] == 6
    for written in (v1_config, plain):  # the CPU, in the config and the summary
        assert set(written["machine"]) == {"cpu", "cpu_flags", "arch", "torch_cpu_capability"}
        assert isinstance(written["machine"]["cpu"], str)
    # A complete run without a final evaluation is not reused as one that has it.
    assert protocol_difference(v1, RunProtocol(
        num_updates=150, eval_every=50, eval_episodes=2, final_eval_episodes=6)) == \
        ("final_eval_episodes", 0, 6)
    _, _, summary, _ = check_run(*_files(v2))  # the schema takes the new fields
    assert summary["final_eval"] == record
    # Killed after the last checkpoint, before the summary: a resume evaluates the same
    # agent on the same starts.
    (v2 / "summary.json").unlink()
    proto = RunProtocol(num_updates=150, eval_every=50, eval_episodes=2, log_every=50,
                        final_eval_episodes=6)
    again = train("dql", cartpole, make_config(get_algo("dql"), TINY), v2, proto, resume=True,
                  quiet=True)
    assert again["final_eval"]["returns"] == record["returns"]


# ---- reading old and damaged runs -----------------------------------------------------------

def _files(run_dir):
    return folder_files(run_dir), tuple(run_dir.parts[-3:])


def test_runs_without_the_new_fields_still_read_and_bad_ones_are_refused(tmp_path):
    run = make_run(tmp_path, "dql", 0, [10.0, 20.0])  # an old run: no machine, no last3
    ids, config, summary, _ = check_run(*_files(run))
    assert ids.seed == 0 and "machine" not in config and "final_last3_return" not in summary
    path = run / "summary.json"
    good = json.loads(path.read_text())
    for bad, reason in [({"machine": {"cpu_flags": "avx2"}}, "machine.cpu_flags"),
                        ({"final_eval": {"update": 200, "episodes": 3, "mean_return": 1.0,
                                         "returns": [1.0]}}, "final_eval.returns"),
                        ({"final_last3_return": float("nan")}, "final_last3_return")]:
        path.write_text(json.dumps({**good, **bad}))
        with pytest.raises(RunFileError, match=reason):
            check_run(*_files(run))


# ---- leaderboard tables under a score rule ----------------------------------------------------

V1_ROW_KEYS = {"algo", "seeds", "n_seeds", "num_updates", "final", "final_return", "best",
               "seed_updates_per_s", "wall_time_s", "configs", "algo_class"}


def _board(tmp_path, final_eval: bool = False):
    runs = tmp_path / "runs"
    curves = {0: [20.0, 60.0, 40.0, 50.0], 1: [10.0, 30.0, 90.0, 70.0]}
    for seed, rets in curves.items():
        run = make_run(runs, "dql", seed, rets)
        if final_eval:
            path = run / "summary.json"
            summary = json.loads(path.read_text())
            summary["final_eval"] = final_eval_record(400, [rets[-1] - 2, rets[-1] + 2],
                                                      1_000_002, lambda r: r / 2)
            path.write_text(json.dumps(summary))
    make_run(runs, "dql", 0, [100.0], dataset_id=DS2)
    return runs


def _doc(out, did=DS):
    return json.loads((out / f"{slug(did)}.json").read_text())


def test_a_v1_build_writes_v1_rows_and_a_v2_build_every_score_per_seed(tmp_path):
    runs = _board(tmp_path)
    build_leaderboards(runs, tmp_path / "v1", expected_sha=EXPECTED_SHA, curves=False)
    v1 = _doc(tmp_path / "v1")
    assert set(v1["rows"][0]) == V1_ROW_KEYS and "score_rule" not in v1
    assert v1["rows"][0]["final"]["per_seed"] == [25.0, 35.0]  # the last evaluation / 2
    build_leaderboards(runs, tmp_path / "v2", expected_sha=EXPECTED_SHA, curves=False,
                       score="last3")
    doc = _doc(tmp_path / "v2")
    row = doc["rows"][0]
    assert doc["score_rule"] == "last3" and "oracle" in doc["best_note"]
    assert row["final"]["per_seed"] == [25.0, pytest.approx(95 / 3, abs=1e-4)]  # last 3
    assert row["final_last3"]["per_seed"] == row["final"]["per_seed"]
    assert row["final_last"]["per_seed"] == [25.0, 35.0]
    assert row["best"]["per_seed"] == [30.0, 45.0] and row["best"]["update_per_seed"] == [200, 300]
    assert row["final_eval"] is None  # v1 runs have none: left out, the same for every row
    md = (tmp_path / "v2" / f"{slug(DS)}.md").read_text()
    assert 'mean of the last 3 evaluations' in md and "best (optimistic, oracle)" in md
    assert "--score last3" in (tmp_path / "v2" / "README.md").read_text()


def test_a_v2_build_reports_the_final_eval_with_its_standard_error(tmp_path):
    runs = _board(tmp_path, final_eval=True)
    build_leaderboards(runs, tmp_path / "lb", expected_sha=EXPECTED_SHA, curves=False,
                       score="last")
    row = _doc(tmp_path / "lb")["rows"][0]
    assert row["final"]["per_seed"] == [25.0, 35.0]  # score = "last": the headline of v1
    fe = row["final_eval"]
    assert fe["per_seed"] == [25.0, 35.0] and fe["episodes"] == [2]
    assert fe["stderr_per_seed"] == [1.0, 1.0] and fe["stderr_mean"] == 1.0  # (2 / 1) / 2
    header = (tmp_path / "lb" / f"{slug(DS)}.csv").read_text().splitlines()[0]
    assert header.endswith("final_eval_stderr_mean,final_eval_episodes")


def test_a_build_keeps_the_tables_rule_and_refuses_to_mix_two(tmp_path):
    runs, out = _board(tmp_path), tmp_path / "lb"
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False, score="last3")
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False, datasets=[DS])
    assert _doc(out)["score_rule"] == "last3"  # e.g. `eval` updating one dataset's table
    with pytest.raises(InvalidInputError, match="score by last3, not --score last"):
        build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False,
                           datasets=[DS], score="last")
    with pytest.raises(InvalidInputError, match="--score must be one of last, last3"):
        build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False, score="mean")


def test_a_protocol_file_states_its_score_rule(tmp_path):
    from offbench.sweep.protocol import load_protocol

    text = ('algos = ["dql"]\ndatasets = ["offbench/cartpole/dqlrnd-v0"]\n{score}'
            '[settings]\nfinal_eval_episodes = 50\n')
    path = tmp_path / "protocol.toml"
    path.write_text(text.format(score=""))
    proto = load_protocol(path)
    assert proto.score is None  # a v1 file: the last evaluation, v1's tables
    assert proto.settings_for("dql", "offbench/cartpole/dqlrnd-v0")["final_eval_episodes"] == 50
    path.write_text(text.format(score='score = "last3"\n'))
    assert load_protocol(path).score == "last3"
    path.write_text(text.format(score='score = "best"\n'))
    with pytest.raises(InvalidInputError, match="score: expected one of last, last3"):
        load_protocol(path)
