"""`offbench collect` from the outside: bad options, absurd budgets, unwritable stores, ids that
leave the store, and full disks (issue 11, items 1, 14, 15, 16 and 17).

Every case ends with one line and exit 2, fails before the collection would have started
(seconds, not the budget), and leaves nothing visible in the store.
"""

from __future__ import annotations

import os
import resource
import subprocess
import time
import uuid

import pytest

from tests._cli import one_line_error, one_line_failure, run, run_subprocess

BASE = ("collect", "--env", "CartPole-v1", "--policy", "dqlrnd", "--steps", "200",
        "--id", "t/bad-v0", "--quiet")


def _store_is_empty(home) -> bool:
    """No dataset and no staging leftovers: only the lock file may remain."""
    root = home / "datasets"
    return not root.exists() or all(p.name == ".lock" for p in root.rglob("*"))


@pytest.mark.parametrize(
    ("extra", "pattern"),
    [
        (("--opt", "lr=abc"), "lr=abc"),
        (("--opt", "lr=nan"), "lr=nan"),
        (("--opt", "hidden=-4"), "hidden"),
        (("--opt", "hidden=0"), "hidden"),
        (("--opt", "batch_size=-3"), "batch_size"),
        (("--opt", "batch_size=0"), "batch_size"),
        (("--opt", "buffer_size=0"), "buffer_size"),
        (("--opt", "train_freq=0"), "train_freq"),
        (("--opt", "target_update=0"), "target_update"),
        (("--opt", "eps_start=5"), "eps_start"),
        (("--opt", "learning_starts=2.5"), "learning_starts"),
        (("--opt", "hidden=100000"), "hidden"),
        # the collector has no such options: one line naming the ones it has
        (("--opt", "target_every=0"), "unknown option 'target_every'"),
        (("--opt", "device=cuda"), "unknown option 'device'"),
        (("--opt", "device=foo"), "Options: batch_size"),
        (("--opt", "lr"), "expected key=value"),
        (("--opt", "lr=1e-3", "--opt", "lr=1e-4"), "given twice"),
        (("--seed", "-1"), "--seed"),
        (("--seed", str(2**40)), "--seed"),
        (("--steps", "0"), "--steps"),
    ],
)
def test_bad_collect_values_are_one_line(extra, pattern, _temp_homes):
    one_line_error(run(*BASE, *extra), pattern)
    assert _store_is_empty(_temp_homes)


@pytest.mark.parametrize(("policy", "opt", "pattern"), [
    ("expert", "eval_episodes=0", "eval_episodes"),
    ("medium", "epsilon=1.5", "epsilon"),
    ("expert", "train_steps=-1", "train_steps"),
    ("random", "lr=1e-3", "Options: none"),
])
def test_level_and_random_options_are_checked(policy, opt, pattern):
    args = ("collect", "--env", "CartPole-v1", "--policy", policy, "--steps", "100",
            "--id", "t/lvl-v0", "--opt", opt, "--quiet")
    one_line_error(run(*args), pattern)


def test_bad_option_from_a_real_process(tmp_path):
    proc = run_subprocess(*BASE, "--opt", "lr=nan", home=tmp_path / "home")
    one_line_failure(proc, "lr=nan")


def test_absurd_step_budget_is_refused_up_front(tmp_path):
    home = tmp_path / "home"
    t0 = time.perf_counter()
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", str(10**12),
                          "--id", "t/huge-v0", "--quiet", home=home, timeout=60)
    one_line_failure(proc, "--steps 1000000000000 would make a dataset")
    # Past the dataset size cap, memory is what bounds the budget.
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", str(10**12),
                          "--id", "t/huge-v0", "--quiet", home=home, timeout=60,
                          env={"OFFBENCH_MAX_DATASET_BYTES": str(10**18)})
    one_line_failure(proc, "of memory")
    assert time.perf_counter() - t0 < 60
    assert _store_is_empty(home)


@pytest.mark.parametrize("where", ["file", "under-file"])
def test_unwritable_store_fails_before_collecting(tmp_path, where):
    blocker = tmp_path / "home-is-a-file"
    blocker.write_text("not a folder\n")
    home = blocker if where == "file" else blocker / "sub"
    t0 = time.perf_counter()
    # a budget that would take minutes: the check must come first
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--policy", "dqlrnd",
                          "--steps", "1000000", "--id", "t/w-v0", "--quiet", home=home)
    one_line_failure(proc, "OFFBENCH_HOME")
    assert time.perf_counter() - t0 < 30
    assert blocker.read_text() == "not a folder\n"


def test_id_that_leaves_the_store_is_refused_at_once(tmp_path):
    home = tmp_path / "a" / "b" / "home"
    t0 = time.perf_counter()
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", "100000",
                          "--id", "../../outside/x-v0", "--quiet", home=home)
    one_line_failure(proc, "not a dataset id")
    assert time.perf_counter() - t0 < 30
    assert not list(tmp_path.rglob("outside"))
    assert not list(tmp_path.rglob("x-v0"))


def _file_size_limit(nbytes):
    def apply():  # in the child: writes past the limit fail with EFBIG (Python ignores SIGXFSZ)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return apply


def test_write_failure_mid_file_is_one_line_and_installs_nothing(tmp_path):
    """The file outgrows the limit while HDF5 writes it: no segfault, no HDF5 error pages."""
    home = tmp_path / "home"
    # 3000 steps: passes the up-front estimate (a quarter of 90 kB), but the file is ~50 kB
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", "3000", "--id",
                          "t/full-v0", "--quiet", home=home,
                          preexec_fn=_file_size_limit(30_000))
    one_line_failure(proc, "writing t/full-v0 failed: File too large")
    assert _store_is_empty(home)
    proc = run_subprocess("datasets", "list", home=home)
    assert proc.returncode == 0 and "t/full-v0" not in proc.stdout


def test_file_size_limit_far_too_small_is_refused_up_front(tmp_path):
    home = tmp_path / "home"
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", "100000", "--id",
                          "t/full-v0", "--quiet", home=home,
                          preexec_fn=_file_size_limit(20_000))
    one_line_failure(proc, "file size limit")
    assert _store_is_empty(home)


@pytest.fixture
def tmpfs(tmp_path):
    """A mounted tmpfs of a given size (skipped where mounting is not allowed)."""
    mounted = []

    def mount(size: str):
        point = tmp_path / f"tmpfs-{uuid.uuid4().hex[:6]}"
        point.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                               str(point)], capture_output=True)
        if done.returncode != 0:
            pytest.skip("cannot mount a tmpfs here (needs root)")
        mounted.append(point)
        return point

    yield mount
    for point in mounted:
        subprocess.run(["umount", "-l", str(point)], capture_output=True)


def test_full_disk_is_refused_up_front(tmpfs):
    home = tmpfs("1m") / "home"
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", "100000", "--id",
                          "t/disk-v0", "--quiet", home=home)
    one_line_failure(proc, "free some disk space")
    assert _store_is_empty(home)


def test_disk_filling_up_during_the_write_is_one_line(tmpfs):
    """Enough room by the estimate, not for the file: ENOSPC inside HDF5's write."""
    point = tmpfs("256k")
    home = point / "home"
    # 22000 steps: 660 kB raw, a quarter of it fits; the file (~320 kB) does not
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--steps", "22000", "--id",
                          "t/disk-v0", "--quiet", home=home)
    one_line_failure(proc, "No space left on device")
    assert _store_is_empty(home)
    assert os.statvfs(point).f_bfree * os.statvfs(point).f_frsize > 200_000  # space is back


def test_read_only_store_fails_before_collecting(tmpfs):
    point = tmpfs("1m")
    (point / "home").mkdir()
    done = subprocess.run(["mount", "-o", "remount,ro", str(point)], capture_output=True)
    if done.returncode != 0:
        pytest.skip("cannot remount the tmpfs read-only here")
    proc = run_subprocess("collect", "--env", "CartPole-v1", "--policy", "dqlrnd", "--steps",
                          "1000000", "--id", "t/ro-v0", "--quiet", home=point / "home")
    one_line_failure(proc, "Read-only file system")
    assert list(point.rglob("*")) == [point / "home"]
