"""The memory regime of a prepare (relightjax.hostmem): large host arrays unmapped when freed inside
``prepare_scope``, reused from the heap after it (the frames' buffers), and compiled programs
dropped only where asked."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import relightjax.hostmem as hm
from relightjax import xla

glibc = pytest.mark.skipif(hm._libc() is None, reason="not glibc: prepare_scope is a no-op")

# 60 blocks of 1 MiB, every other one freed: the freed ones sit between live ones, so only a mapped
# block (one munmap per free) gives its pages back; a heap block stays resident (no trim is called)
_PROBE = textwrap.dedent("""
    import json, sys
    import numpy as np
    import relightjax.hostmem as hm

    def rss():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20

    def freed_mib():
        blocks = [np.ones(1 << 17) for _ in range(60)]  # 1 MiB each, written (resident)
        before = rss()
        del blocks[::2]
        return before - rss()

    case = sys.argv[1]
    if case == "default":  # glibc's own rule: freeing a mapped 16 MiB block raises the threshold to it
        warm = np.ones(2 << 20); del warm
        print(json.dumps(freed_mib()))
    elif case == "inside":
        with hm.prepare_scope():
            print(json.dumps(freed_mib()))
    else:
        with hm.prepare_scope():
            pass
        print(json.dumps(freed_mib()))
""")


def _freed(case: str) -> float:
    # each case in a fresh process, so the allocator's state is the probe's own
    p = subprocess.run([sys.executable, "-c", _PROBE, case], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return float(json.loads(p.stdout.strip().splitlines()[-1]))


@glibc
def test_inside_the_scope_freed_arrays_leave_and_after_it_the_heap_reuses_them():
    # 30 blocks of 1 MiB freed between live ones. Inside the scope each was its own mapping, so
    # ~30 MiB leave at once; under glibc's raised threshold, and under the 32 MiB the scope sets
    # as it closes (the frames' regime), they are heap blocks and stay resident
    inside, default, after = _freed("inside"), _freed("default"), _freed("after")
    assert inside > 25, (inside, default, after)
    assert default < 5, (inside, default, after)
    assert after < 5, (inside, default, after)


def test_programs_are_dropped_only_inside_a_scope_that_asks():
    traces = []

    @xla.jit
    def f(x):
        traces.append(1)
        return x * 2.0

    x = np.float32(1.5)
    f(x)
    hm.release()
    f(x)
    assert len(traces) == 1  # a plain release keeps compiled programs
    with hm.prepare_scope():
        hm.release()
        f(x)
    assert len(traces) == 1
    with hm.prepare_scope(programs=True):
        hm.release()
        f(x)
    assert len(traces) == 2  # traced and compiled again
    with hm.prepare_scope(programs=True):
        pass
    f(x)
    assert len(traces) == 3  # the scope drops them as it closes too (the frames compile after it)
    f(x)
    assert len(traces) == 3


def test_prepare_that_releases_its_programs_relights_bit_for_bit_the_same():
    """``release_programs=True`` (the command line's prepare) drops the offline steps' programs and
    changes no value: the same programs compile again where needed."""
    import importlib

    from relightjax.bench import scaled_scene
    from relightjax.demo import demo_scene_path
    from relightjax.pipeline import prepare
    from relightjax.scene import load_scene

    bake_mod = importlib.import_module("relightjax.bake")
    scene = scaled_scene(load_scene(demo_scene_path()), 0.02)
    import equinox as eqx
    import jax.numpy as jnp

    d = np.array([0.4, 0.5, 0.77], np.float32)
    target = eqx.tree_at(lambda lt: lt.sun_direction, scene.lighting, jnp.asarray(d / np.linalg.norm(d))[None])
    out = {}
    for release in (True, False):
        p = prepare(scene, interreflection="on", release_programs=release)
        assert p.interreflection["on"]
        # the bake's soft-shadow program: dropped as the prepare closed, or kept
        out[release] = (bake_mod._soft._cache_size(), np.asarray(p.relighter(target)), np.asarray(p.bake.irradiance))
    assert out[True][0] == 0 and out[False][0] >= 1
    np.testing.assert_array_equal(out[True][1], out[False][1])
    np.testing.assert_array_equal(out[True][2], out[False][2])
