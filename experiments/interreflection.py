"""Interreflection off / on / auto against Mitsuba's truth on the reference scenes.

    python experiments/interreflection.py                      # configs/interreflection.yaml
    python experiments/interreflection.py --scenes room --set patches=4096

Renders (or reuses) the bundles under ``outputs/accuracy/`` and writes the JSON report and the
tables included by ``docs/interreflection.md``. The logic is
:mod:`relightjax.reference.indirect_eval`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
try:
    import relightjax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def _tables(path: Path, text: str) -> None:
    """Replace the tables between the page's ``<!-- tables -->`` markers."""
    page = path.read_text()
    head, _, rest = page.partition("<!-- tables -->")
    _, _, tail = rest.partition("<!-- /tables -->")
    path.write_text(head + "<!-- tables -->\n" + text + "<!-- /tables -->" + tail)


def main(argv=None) -> int:
    from relightjax.reference import accuracy as acc
    from relightjax.reference import indirect_eval as ev

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "interreflection.yaml"))
    ap.add_argument("--scenes", nargs="*", help="subset of the config's scenes")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="transport option overrides")
    ap.add_argument("--json", help="write the JSON report here instead of the config's path")
    ap.add_argument("--no-docs", action="store_true", help="do not rewrite the markdown tables")
    ap.add_argument("--from-json", help="only rewrite the docs' tables from this JSON report")
    a = ap.parse_args(argv)
    raw = yaml.safe_load(Path(a.config).read_text())
    transport = dict(raw.pop("transport", None) or {})
    md, js = raw.pop("markdown"), raw.pop("json")
    for kv in a.set:
        k, _, v = kv.partition("=")
        transport[k] = yaml.safe_load(v)
    cfg = acc.load_config(None, raw)
    cfg["transport"] = transport
    if a.from_json:
        rep = json.loads(Path(a.from_json).read_text())
        _tables(ROOT / md, ev.markdown(rep))
        return 0
    t0 = time.perf_counter()
    log = lambda m: print(f"{time.perf_counter() - t0:7.1f}s {m}", flush=True)
    rep = ev.run(cfg, scenes=a.scenes, log=log)
    out = Path(a.json or (ROOT / js))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rep, indent=1, default=float))
    if not a.no_docs:
        _tables(ROOT / md, ev.markdown(rep))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
