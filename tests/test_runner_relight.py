"""``relightjax run CONFIG --small`` for the paper's Fig. 4 and Fig. 5 configs and the sun
sweep (checks in tests/runner_checks.py)."""

from __future__ import annotations

import os

import pytest
from runner_checks import configs, run_small


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    return tmp_path_factory.mktemp("bundles")


@pytest.mark.parametrize("config", configs("test_runner_relight"), ids=os.path.basename)
def test_config_runs_small(config, tmp_path, bundles, capsys):
    run_small(config, tmp_path, bundles, capsys)
