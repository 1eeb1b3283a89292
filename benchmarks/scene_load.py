"""Seconds per `load_scene` of the small bundle the scene fuzz tests load hundreds of times
(tests/test_scene.py), next to a plain `yaml.safe_load` of the same file in the same run (the
floor any loader pays). Moved here from a wall-clock assert in the tests (< 50 ms per load).

    python benchmarks/scene_load.py [--repeat 20]

Prints JSON: median milliseconds of each, their ratio, the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))


def _median_ms(fn, repeat: int) -> float:
    fn()  # warm: first-call imports and caches
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def main() -> int:
    import yaml

    from relightjax.scene import load_scene
    from test_scene import make_bundle, valid_dict, write_yaml

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = make_bundle(Path(tmp) / "bundle")
        p = write_yaml(folder, valid_dict(), name="timing.yaml")
        load_ms = _median_ms(lambda: load_scene(p), args.repeat)
        yaml_ms = _median_ms(lambda: yaml.safe_load(p.read_text()), args.repeat)
    print(json.dumps({"load_scene_ms": load_ms, "yaml_safe_load_ms": yaml_ms, "ratio": load_ms / yaml_ms,
                      "repeat": args.repeat, "load_average": os.getloadavg()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
