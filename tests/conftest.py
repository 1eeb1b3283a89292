import os
import sys

# the tests import shared analytic scenes from tests/scenes.py
sys.path.insert(0, os.path.dirname(__file__))

import jax
import pytest
from ci_reference import pytest_make_collect_report, pytest_runtest_makereport  # noqa: F401 - hooks

pytest_plugins = ["pytester"]

# strict dtype promotion (STYLE.md, as in equinox/optimistix): an op mixing float32 with int or
# bool arrays raises instead of promoting silently; Python scalars stay weakly typed
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow (24 MP, a million triangles: minutes each)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow") or os.environ.get("RELIGHTJAX_RUN_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow (or RELIGHTJAX_RUN_SLOW=1)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
