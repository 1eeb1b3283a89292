"""Accuracy of relightjax against Mitsuba 3 on three scene families (courtyard, room, clutter).

    python experiments/accuracy.py                       # configs/accuracy.yaml
    python experiments/accuracy.py --scenes room --force # re-render one scene's bundle

Generates (or reuses) the bundles under ``outputs/accuracy/``, relights every target per pixel
and per vertex, compares with Mitsuba's render and with the oracle ratios, and writes
``outputs/accuracy/accuracy.json``, the tables of ``docs/accuracy.md`` and
``docs/accuracy_errors.png``. The logic lives in :mod:`relightjax.reference.accuracy`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
try:
    import relightjax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from relightjax.reference import accuracy as acc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "accuracy.yaml"))
    ap.add_argument("--scenes", nargs="*", help="subset of the config's scenes")
    ap.add_argument("--force", action="store_true", help="re-render bundles even when they match")
    ap.add_argument("--no-docs", action="store_true", help="do not touch docs/accuracy.md and the figure")
    ap.add_argument("--from-json", action="store_true",
                    help="only rewrite the tables of docs/accuracy.md from the config's existing JSON report")
    ap.add_argument("--diagnostics", action="store_true",
                    help="enable the gap diagnostics (soft target shadows, 2x2 pixels) for every chosen scene")
    ap.add_argument("--no-vertex", action="store_true", help="skip the per-vertex variant")
    ap.add_argument("--json", help="write the JSON report here instead of the config's path")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    start = time.strftime("%H:%M:%S")
    log = lambda m: print(f"{time.perf_counter() - t0:7.1f}s {m}", flush=True)
    cfg = acc.load_config(a.config)
    if a.json:
        cfg["json"] = a.json
    for name, sc in cfg["scenes"].items():
        sc = cfg["scenes"][name] = dict(sc or {})
        if a.diagnostics:
            sc["diagnostics"] = dict(sc.get("diagnostics") or {}, enabled=True)
        if a.no_vertex:
            sc["vertex"] = dict(sc.get("vertex") or {}, enabled=False)
    for k in ("out_dir", "json", "markdown", "figure"):  # relative to the checkout, not the cwd
        if not Path(cfg[k]).is_absolute():
            cfg[k] = str(ROOT / cfg[k])
    if a.from_json:
        report = json.loads(Path(cfg["json"]).read_text())
        acc.write_markdown(report, cfg["markdown"])
        print(acc.markdown_tables(report))
        return 0
    load0 = os.getloadavg()[0]
    report = acc.run(cfg, scenes=a.scenes, log=log, force=a.force)
    report["machine"] = (f"{os.cpu_count()} CPUs, 1-min load average {load0:.1f} at the start and "
                         f"{os.getloadavg()[0]:.1f} at the end")
    report["started"] = start
    report["command"] = " ".join(["python", "experiments/accuracy.py"] + (argv if argv is not None else sys.argv[1:]))
    out = Path(cfg["json"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(acc.strip_images(report), indent=2))
    log(f"wrote {out}")
    if not a.no_docs:
        acc.error_figure(report, cfg["figure"])
        acc.write_markdown(report, cfg["markdown"])
        log(f"wrote {cfg['markdown']} and {cfg['figure']}")
    print(acc.markdown_tables(report))
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
