"""Every config in configs/ runs through ``relightjax run CONFIG --small`` (its ``small`` block: a
tenth of the size for the relight configs, with interreflection off (its ``auto`` probe costs
~14 s of CPU even at 64x48: paper_fig1 --small took 41.7 s of CPU with it, 27.4 s without), 40x30 Mitsuba ``scalar_rgb`` renders at 4 spp for the
reference kinds) and writes what it promises (tests/runner_checks.py has the checks of each kind).

The configs are run by the tests/test_runner_*.py files, a group of configs each (so
``--dist loadfile`` spreads them over the workers); this file checks every config is in exactly
one group, that every kind has a config, and the runner's errors.

The three Mitsuba kinds share one folder of bundles (their small render settings are the same),
so the courtyard is rendered once (tests/test_runner_reference.py); runtime_vs_error is cut to a
baseline and two knobs there (its own test, tests/test_runtime_vs_error.py, runs the whole small grid).
"""

from __future__ import annotations

import collections
import os

from runner_checks import CONFIGS, GROUPS, kind_of

from relightjax.cli import main
from relightjax.experiment import KINDS, load_config


def test_every_config_is_run_by_one_group():
    names = collections.Counter(n for g in GROUPS.values() for n in g)
    assert sorted(names) == sorted(map(os.path.basename, CONFIGS)) and set(names.values()) == {1}, names
    here = os.path.dirname(os.path.abspath(__file__))
    assert all(os.path.isfile(os.path.join(here, f"{g}.py")) for g in GROUPS)


def test_every_config_has_a_registered_kind_and_a_small_block():
    assert {kind_of(p) for p in CONFIGS} == set(KINDS)  # every kind has a config, every config a kind
    for p in CONFIGS:
        assert isinstance(load_config(p).get("small"), dict), f"{os.path.basename(p)} has no 'small' block"


def test_unknown_key_names_file_and_key(tmp_path, capsys):
    for kind, key in (("accuracy", "resolutoin"), ("runtime_vs_error", "grid.per_vertx"),
                      ("interreflection", "transport.patchez"), ("crude_vs_fitted", "fits[0].foo")):
        p = tmp_path / f"{kind}.yaml"
        body = {"accuracy": "resolutoin: [4, 3]", "runtime_vs_error": "grid: {per_vertx: [[1, 2]]}",
                "interreflection": "transport: {patchez: 3}", "crude_vs_fitted": "fits: [{name: a, foo: 1}]"}[kind]
        p.write_text(f"kind: {kind}\n{body}\n")
        assert main(["run", str(p), "-o", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(p) in err and f"'{key}'" in err and "unknown key" in err, err
        assert not os.path.exists(tmp_path / "out" / kind)  # nothing written
    p = tmp_path / "nosmall.yaml"
    p.write_text("kind: crude_vs_fitted\n")
    assert main(["run", str(p), "--small", "-o", str(tmp_path / "out")]) == 2
    assert "'small'" in capsys.readouterr().err
