"""Memory stays bounded (issue 6): big images and big meshes through the whole pipeline.

Each case runs ``benchmarks/stress_memory.py`` in a fresh process (so the peak resident set
size is the case's own) and checks the relit frames are finite. In CI: the memory
peak of the bundled scene must grow by less than 0.5 GiB per megapixel from 1 MP to 4 MP (12 GiB
at 24 MP), and a 41k-triangle mesh runs through the shadow index. With ``--run-slow`` the
real thing: a 24 MP relight and a 983k-triangle mesh, each below 20 GiB.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "stress_memory.py")
BUDGET_GIB = 20.0  # of the 24 GiB machine: room for the OS and the test runner


def run(*args, timeout=1800) -> dict:
    p = subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


def check_frames(res, cases):
    for c in cases:
        assert res[f"{c}_finite"], f"{c}: non-finite pixels"
        assert 0.01 < res[f"{c}_mean"] < 10, res[f"{c}_mean"]


def test_memory_grows_under_half_a_gib_per_megapixel():
    # the peak's growth per megapixel between a 1 MP and a 4 MP run (at 1 MP compilation and the
    # imports set most of the peak, so the difference is the image's arrays). Measured here: 24 MP
    # peaked at 5.4 GiB (0.22 GiB per MP), 8 MP at 2.9 GiB in the -n 2 suite (2026-12-18, load
    # 12): that one run was nearly the whole suite's 3 GiB budget. 0.5 GiB per MP keeps 24 MP at
    # 12 GiB, inside the 24 GiB machine with room to spare; the 24 MP run itself is --run-slow.
    small, big = run("--case", "24mp", "--mp", "1"), run("--case", "24mp", "--mp", "4")
    assert small["megapixels"] > 0.95 and big["megapixels"] > 3.9
    for r in (small, big):
        check_frames(r, ("sun_moved", "intensity_only"))
    slope = (big["peak_rss_gib"] - small["peak_rss_gib"]) / (big["megapixels"] - small["megapixels"])
    assert slope < 0.5, (small["peak_rss_gib"], big["peak_rss_gib"], slope)


def test_a_large_mesh_runs_through_the_shadow_index():
    r = run("--case", "mesh", "--spheres", "2", "--subdivisions", "5", "--mesh-mp", "0.1")
    assert r["triangles"] == 2 + 2 * 20 * 4**5 and r["index"]
    check_frames(r, ("sun_moved", "intensity_only", "point_added"))
    assert r["peak_rss_gib"] < 4.0, r["peak_rss_gib"]


@pytest.mark.slow
def test_24_megapixels():
    r = run("--case", "24mp", "--mp", "24")
    assert r["megapixels"] > 23.5
    check_frames(r, ("sun_moved", "intensity_only"))
    assert r["peak_rss_gib"] < BUDGET_GIB, r["peak_rss_gib"]


@pytest.mark.slow
def test_a_million_triangles():
    r = run("--case", "mesh", "--spheres", "3", "--subdivisions", "7")
    assert r["triangles"] >= 980_000 and r["index"]
    check_frames(r, ("sun_moved", "intensity_only", "point_added"))
    assert r["peak_rss_gib"] < BUDGET_GIB, r["peak_rss_gib"]
