import ctypes
import gc
import os
import shutil
import sys
import tempfile

# the tests import shared analytic scenes from tests/scenes.py
sys.path.insert(0, os.path.dirname(__file__))

# One persistent compilation cache for the whole run (set before JAX is imported): the two
# pytest-xdist workers and every subprocess (the CLI, the notebooks' kernels, the stress scripts)
# read back a program another already compiled. Compiling is most of this suite's time: the tiny
# accuracy run compiled 449 programs for 220 s of its 346 s (load 9). The folder is new for each
# run, so nothing is carried over from an earlier run or from the user's own cache.
# (the controller names the folder; pytest-xdist's workers inherit its environment)
if "PYTEST_XDIST_WORKER" not in os.environ:
    os.environ["RELIGHTJAX_TESTS_JAX_CACHE"] = os.path.join(tempfile.gettempdir(), f"relightjax-tests-jax-cache-{os.getpid()}")
_CACHE = os.environ["RELIGHTJAX_TESTS_JAX_CACHE"]
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.05")
os.environ.setdefault("RELIGHTJAX_COMPILE_CACHE", os.environ["JAX_COMPILATION_CACHE_DIR"])

import jax  # noqa: E402
import pytest  # noqa: E402
from ci_reference import pytest_make_collect_report, pytest_runtest_makereport  # noqa: F401 - hooks

pytest_plugins = ["pytester"]

# strict dtype promotion (STYLE.md, as in equinox/optimistix): an op mixing float32 with int or
# bool arrays raises instead of promoting silently; Python scalars stay weakly typed
jax.config.update("jax_numpy_dtype_promotion", "strict")


def _malloc_trim():
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """After each test file, drop JAX's in-memory caches of traced and compiled programs and hand
    the freed memory back to the OS. A pytest-xdist worker runs many files, and every program
    compiled stays resident otherwise (a worker grew to 2 GiB halfway through the suite and a
    single process peaked at 6.1 GiB); a later file that needs a program again reads it back
    from the run's persistent compilation cache."""
    yield
    jax.clear_caches()
    gc.collect()
    _malloc_trim()


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow (24 MP, a million triangles: minutes each)")


# The longest test files first (measured, -n 2 --dist loadfile; docs/performance.md "Test suite"):
# pytest-xdist hands out whole files in collection order (with the reorder by test count off,
# pytest_configure), so a long file handed out late kept one worker busy while the other idled.
# Longest-first keeps the two workers' totals within about one short file of each other.
LONG_FILES_FIRST = ("test_light_fit_mitsuba.py", "test_accuracy.py", "test_estimate.py", "test_runtime_vs_error.py",
                    "test_calibrate.py", "test_presets.py", "test_notebooks.py", "test_footprint.py", "test_relight.py",
                    "test_memory.py", "test_runner_reference.py", "test_runner_cvf.py", "test_runner_figs.py",
                    "test_runner_relight.py")


def pytest_configure(config):
    # pytest-xdist (>= 3.6) would reorder the files by their number of tests, which put the long
    # files with few tests (test_accuracy, test_light_fit_mitsuba) last: keep the order above
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def _order_longest_first(items):
    rank = {name: i for i, name in enumerate(LONG_FILES_FIRST)}
    key = lambda item: rank.get(os.path.basename(str(item.path)), len(rank))
    items[:] = sorted(items, key=key)  # stable: within a file (and among the rest) the order stays


def pytest_collection_modifyitems(config, items):
    _order_longest_first(items)
    if config.getoption("--run-slow") or os.environ.get("RELIGHTJAX_RUN_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow (or RELIGHTJAX_RUN_SLOW=1)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def pytest_sessionfinish(session, exitstatus):
    # the run's compilation cache goes with the run (the controller finishes after its workers)
    if not os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("JAX_COMPILATION_CACHE_DIR") == _CACHE:
        shutil.rmtree(_CACHE, ignore_errors=True)
