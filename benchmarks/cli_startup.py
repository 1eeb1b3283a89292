"""Seconds a user waits at the command line for `relightjax --help` and for an input error, next to
what the same interpreter takes to import the heavy stack the CLI used to import first (JAX,
colour-science, trimesh, OpenImageIO through relightjax.pipeline and the viewer) and to start a
bare interpreter, in the same run.

    python benchmarks/cli_startup.py [--repeat 5]

Prints JSON: the median wall seconds of each case over ``--repeat`` fresh interpreters, and the
load average (a loaded 2-core machine inflates every number; compare within one run).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

CASES = {
    "help": ["--help"],
    "relight_help": ["relight", "--help"],
    "missing_scene": ["relight", "missing.yaml", "target.yaml", "-o", "out.exr"],
    "ratio_png": ["relight", "missing.yaml", "target.yaml", "-o", "out.exr", "--ratio", "r.png"],
    "no_output_folder": ["fit", "missing.yaml", "-o", "nodir/L.yaml"],
}
PEER = "import relightjax.pipeline, relightjax.view.server"  # what `relightjax --help` imported before


def _wall(argv, cwd) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=cwd, capture_output=True, check=False)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    out = {"load_average_before": os.getloadavg(), "repeat": args.repeat, "median_s": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, argv in CASES.items():
            ts = [_wall([sys.executable, "-m", "relightjax.cli", *argv], tmp) for _ in range(args.repeat)]
            out["median_s"][name] = statistics.median(ts)
        ts = [_wall([sys.executable, "-c", PEER], tmp) for _ in range(args.repeat)]
        out["median_s"]["peer_heavy_imports"] = statistics.median(ts)
        ts = [_wall([sys.executable, "-c", "pass"], tmp) for _ in range(args.repeat)]
        out["median_s"]["peer_bare_python"] = statistics.median(ts)  # the floor: interpreter start-up
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
