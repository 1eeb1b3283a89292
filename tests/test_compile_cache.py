"""relightjax.compile_cache: which folder the command line's persistent compilation cache uses."""

import os

from relightjax import compile_cache


def test_folder_follows_the_environment(monkeypatch, tmp_path):
    for off in ("off", "0", "", "No"):
        monkeypatch.setenv("RELIGHTJAX_COMPILE_CACHE", off)
        assert compile_cache.cache_folder() is None, off
    monkeypatch.setenv("RELIGHTJAX_COMPILE_CACHE", str(tmp_path / "c"))
    assert compile_cache.cache_folder() == str(tmp_path / "c")
    monkeypatch.delenv("RELIGHTJAX_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.cache_folder() == os.path.join(str(tmp_path / "xdg"), "relightjax", "jax")


def test_enable_keeps_a_folder_jax_already_has(monkeypatch):
    # the test session's own cache (tests/conftest.py) is set through JAX: enable() must not move it
    import jax

    have = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("RELIGHTJAX_COMPILE_CACHE", "off")
    assert compile_cache.enable() == (have or None)
    assert jax.config.jax_compilation_cache_dir == have
