"""Pyflakes' rules over the whole tree (ruff, ``[tool.ruff.lint]`` in pyproject.toml): an
undefined name is a crash waiting on a code path no test takes, an unused import or variable a
leftover. The check fails with ruff's own report."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_pyflakes_rules_pass_on_the_tree():
    pytest.importorskip("ruff")
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_check_catches_an_undefined_name(tmp_path):
    """The same command fails on a file that uses a name it never defines (so a pass above means
    something)."""
    pytest.importorskip("ruff")
    (tmp_path / "bad.py").write_text("def f():\n    return undefined_name + 1\n")
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--select", "F", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "F821" in r.stdout, r.stdout + r.stderr
