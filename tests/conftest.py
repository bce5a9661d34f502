"""Every test gets its own empty OFFBENCH_HOME and Minari data dir (Minari's tests do the same)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _temp_homes(tmp_path, monkeypatch):
    home = tmp_path / "offbench-home"
    monkeypatch.setenv("OFFBENCH_HOME", str(home))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari-datasets"))
    monkeypatch.delenv("OFFBENCH_REMOTE", raising=False)
    yield home


@pytest.fixture
def without_plugins(monkeypatch):
    """Hide installed plug-ins (algorithms, loggers): a test that asserts a did-you-mean or
    a list of known names must not depend on what else is installed (the README's own
    ``ddqn`` is closer to ``dqn`` than ``dql`` is)."""
    from offbench.agents import registry
    from offbench.train import loggers

    monkeypatch.setattr(registry, "_plugins", dict)
    monkeypatch.setattr(loggers, "_plugins", dict)
