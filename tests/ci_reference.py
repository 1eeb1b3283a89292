"""Pytest hooks: with ``CI=true`` a test skipped because Mitsuba (the independent reference
renderer, a test dependency) cannot be imported fails instead, so CI cannot pass by silently
dropping the independent-renderer checks. Off CI a missing Mitsuba still skips them.

Imported by conftest.py (and loadable as ``-p ci_reference``).
"""

from __future__ import annotations

import os

import pytest


def _ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def _mitsuba_skip(rep) -> bool:
    return rep.skipped and "mitsuba" in str(rep.longrepr).lower()


def _fail(rep) -> None:
    reason = rep.longrepr[-1] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    rep.outcome = "failed"
    rep.longrepr = (f"CI=true and Mitsuba is missing, so an independent-renderer test would be skipped ({reason}): "
                    "install the test extra, pip install '.[test]'")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if _ci() and _mitsuba_skip(rep):
        _fail(rep)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    rep = outcome.get_result()
    if _ci() and _mitsuba_skip(rep):  # a module-level pytest.importorskip("mitsuba")
        _fail(rep)
