"""``relightjax run CONFIG --small`` for the Mitsuba reference kinds (accuracy, interreflection,
runtime_vs_error): they share one folder of bundles, so the courtyard is rendered once
(checks in tests/runner_checks.py)."""

from __future__ import annotations

import os

import pytest
from runner_checks import configs, run_small


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    return tmp_path_factory.mktemp("bundles")


@pytest.mark.parametrize("config", configs("test_runner_reference"), ids=os.path.basename)
def test_config_runs_small(config, tmp_path, bundles, capsys):
    run_small(config, tmp_path, bundles, capsys)
