"""Keep a prepare's resident memory down: freed heap back to the OS between its long steps, large
host arrays mapped one by one while it runs, and (optionally) its compiled programs dropped.

- ``malloc_trim(0)`` returns freed heap pages. XLA's compiler and the numpy precompute allocate and
  free hundreds of MiB, and glibc keeps freed arenas mapped (measured on the demo at 1 MP,
  interreflection off: peak 1.17 -> 1.07 GiB).
- glibc serves an allocation from a fresh mapping only above its *mmap threshold*, and raises that
  threshold to the size of each mapped block freed (up to 32 MiB). After the first large numpy
  temporary of a prepare, every later one below 32 MiB came from the heap, where the holes between
  live blocks stay resident even after a trim. Inside :func:`prepare_scope` the threshold is fixed
  at 128 KiB, so each large array is unmapped when it is freed. On leaving it the threshold is set
  to the 32 MiB ceiling glibc's own rule reaches (and the trim threshold to twice that, as that rule
  keeps it): the frames' buffers are then reused from the heap as before. A 128 KiB threshold during
  the frames tripled them (8.6 -> 25 ms for a moved sun at 1 MP: every buffer page-faulted afresh).
- ``programs=True``: :func:`release` also drops every compiled JAX program of the process
  (``jax.clear_caches()``). An XLA:CPU executable holds tens of MiB (the shadow-ray program of a
  10k-triangle scene ~30 MiB), and a prepare compiles ~170, most of them used once.

All of it is a no-op where the C library is not glibc (``mallopt`` / ``malloc_trim`` missing)."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc
import threading

__all__ = ["prepare_scope", "release"]

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: the mmap threshold inside :func:`prepare_scope` (glibc's initial value, held fixed)
PREPARE_MMAP_THRESHOLD = 128 << 10
#: the thresholds after it: glibc's dynamic ceiling on 64-bit systems, and twice that for the trim
AFTER_MMAP_THRESHOLD = 32 << 20
AFTER_TRIM_THRESHOLD = 64 << 20

_lock = threading.Lock()
_depth = 0
_programs = 0


@functools.lru_cache(maxsize=1)
def _libc():
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name or "libc.so.6")
        return lib if hasattr(lib, "malloc_trim") and hasattr(lib, "mallopt") else None
    except OSError:
        return None


def _mallopt(param: int, value: int) -> bool:
    lib = _libc()
    return bool(lib is not None and lib.mallopt(ctypes.c_int(param), ctypes.c_int(value)))


def release() -> bool:
    """Return freed heap pages to the OS (inside a ``prepare_scope(programs=True)``, after dropping
    JAX's compiled programs); True where glibc did it."""
    if _programs:
        import jax

        jax.clear_caches()
        gc.collect()
    lib = _libc()
    return bool(lib is not None and lib.malloc_trim(0))


@contextlib.contextmanager
def prepare_scope(programs: bool = False):
    """The memory regime of a prepare (see the module's docstring); nests, and is shared by threads
    (the thresholds are the process's). ``programs``: :func:`release` also drops compiled programs
    while any scope that asked for it is open."""
    global _depth, _programs
    with _lock:
        if _depth == 0:
            _mallopt(M_MMAP_THRESHOLD, PREPARE_MMAP_THRESHOLD)
        _depth += 1
        _programs += bool(programs)
    try:
        yield
    finally:
        release()  # the last step's programs too (asked for): the frames compile after this
        with _lock:
            _depth -= 1
            _programs -= bool(programs)
            if _depth == 0:
                _mallopt(M_MMAP_THRESHOLD, AFTER_MMAP_THRESHOLD)
                _mallopt(M_TRIM_THRESHOLD, AFTER_TRIM_THRESHOLD)
