"""Give freed host heap back to the operating system between the long steps of a prepare.

XLA's compiler and the numpy precompute allocate and free hundreds of MiB; glibc's allocator
keeps freed arenas mapped, so a process's resident set only grows. ``malloc_trim(0)`` returns
them (measured on the demo at 1 MP, interreflection off: peak 1.17 -> 1.07 GiB). A no-op where
the C library is not glibc."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.lru_cache(maxsize=1)
def _trim():
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name or "libc.so.6")
        return lib.malloc_trim
    except (OSError, AttributeError):
        return None


def release() -> bool:
    """Return freed heap pages to the OS; True where glibc did it."""
    f = _trim()
    return bool(f is not None and f(0))
